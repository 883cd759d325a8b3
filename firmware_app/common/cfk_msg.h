/*
 * cfk_msg: the per-frame result the GAP8 sends to the STM32 (C99, no heap, no floating point).
 *
 * 16 bytes, little-endian, the same over CPX (one APP packet, GAP8 -> STM32) and over the raw UART link:
 *   0  u8   magic 0xCF
 *   1  u8   version (1)
 *   2  u32  frame id (the GAP8's frame counter)
 *   6  u16  u, 1/16 px (image column of the target)
 *   8  u16  v, 1/16 px (image row)
 *  10  u16  LED-on probability, 1/65535
 *  12  u16  confidence (sigmoid of the position map's maximum), 1/65535
 *  14  u16  CRC-16/CCITT-FALSE of bytes 0..13
 * On a byte stream (UART) the parser resynchronises on the magic byte after garbage or a bad CRC.
 * The Python twin is cfkit/deploy/message.py.
 */
#ifndef CFK_MSG_H
#define CFK_MSG_H

#include <stddef.h>
#include <stdint.h>

#define CFK_MSG_MAGIC 0xCFu
#define CFK_MSG_VERSION 1u
#define CFK_MSG_SIZE 16u

typedef struct {
    uint32_t frame_id;
    uint16_t u_q4;
    uint16_t v_q4;
    uint16_t led_q16;
    uint16_t confidence_q16;
} cfk_msg_t;

/* Stream parser state (caller-owned). */
typedef struct {
    uint8_t buf[CFK_MSG_SIZE];
    uint8_t len;
    uint32_t messages;      /* good messages so far */
    uint32_t bad_crc;       /* frames with the magic and version but a wrong CRC */
    uint32_t skipped_bytes; /* bytes dropped while resynchronising */
} cfk_msg_parser_t;

uint16_t cfk_crc16(const uint8_t *data, size_t size);
void cfk_msg_encode(const cfk_msg_t *msg, uint8_t out[CFK_MSG_SIZE]);
/* 1 if `in` is a valid message (then *msg is filled), 0 otherwise. */
int cfk_msg_decode(const uint8_t in[CFK_MSG_SIZE], cfk_msg_t *msg);
void cfk_msg_parser_init(cfk_msg_parser_t *parser);
/* Feed one byte; returns 1 when it completed a valid message (then *msg is filled). */
int cfk_msg_parser_feed(cfk_msg_parser_t *parser, uint8_t byte, cfk_msg_t *msg);

#endif /* CFK_MSG_H */
