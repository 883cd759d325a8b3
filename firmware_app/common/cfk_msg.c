/* cfk_msg: see cfk_msg.h. */
#include "cfk_msg.h"

uint16_t cfk_crc16(const uint8_t *data, size_t size)
{
    /* CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final xor. */
    uint32_t crc = 0xFFFFu;
    size_t i;
    unsigned bit;
    for (i = 0; i < size; i++) {
        crc ^= (uint32_t)data[i] << 8;
        for (bit = 0; bit < 8u; bit++) {
            crc = ((crc & 0x8000u) ? ((crc << 1) ^ 0x1021u) : (crc << 1)) & 0xFFFFu;
        }
    }
    return (uint16_t)crc;
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

void cfk_msg_encode(const cfk_msg_t *msg, uint8_t out[CFK_MSG_SIZE])
{
    out[0] = CFK_MSG_MAGIC;
    out[1] = CFK_MSG_VERSION;
    put16(out + 2, (uint16_t)(msg->frame_id & 0xFFFFu));
    put16(out + 4, (uint16_t)(msg->frame_id >> 16));
    put16(out + 6, msg->u_q4);
    put16(out + 8, msg->v_q4);
    put16(out + 10, msg->led_q16);
    put16(out + 12, msg->confidence_q16);
    put16(out + 14, cfk_crc16(out, CFK_MSG_SIZE - 2u));
}

static int header_ok(const uint8_t *in, size_t len)
{
    return (len < 1u || in[0] == CFK_MSG_MAGIC) && (len < 2u || in[1] == CFK_MSG_VERSION);
}

int cfk_msg_decode(const uint8_t in[CFK_MSG_SIZE], cfk_msg_t *msg)
{
    if (!header_ok(in, CFK_MSG_SIZE) || get16(in + 14) != cfk_crc16(in, CFK_MSG_SIZE - 2u)) {
        return 0;
    }
    msg->frame_id = (uint32_t)get16(in + 2) | ((uint32_t)get16(in + 4) << 16);
    msg->u_q4 = get16(in + 6);
    msg->v_q4 = get16(in + 8);
    msg->led_q16 = get16(in + 10);
    msg->confidence_q16 = get16(in + 12);
    return 1;
}

void cfk_msg_parser_init(cfk_msg_parser_t *parser)
{
    parser->len = 0;
    parser->messages = 0;
    parser->bad_crc = 0;
    parser->skipped_bytes = 0;
}

/* Drop bytes from the front until the buffer starts like a message again (or is empty). */
static void resync(cfk_msg_parser_t *p)
{
    uint8_t start = 1;
    uint8_t i;
    while (start < p->len && !header_ok(p->buf + start, (size_t)(p->len - start))) {
        start++;
    }
    for (i = 0; start + i < p->len; i++) {
        p->buf[i] = p->buf[start + i];
    }
    p->skipped_bytes += start;
    p->len = (uint8_t)(p->len - start);
}

int cfk_msg_parser_feed(cfk_msg_parser_t *p, uint8_t byte, cfk_msg_t *msg)
{
    p->buf[p->len++] = byte;
    while (p->len > 0u && !header_ok(p->buf, p->len)) {
        resync(p);
    }
    if (p->len < CFK_MSG_SIZE) {
        return 0;
    }
    if (cfk_msg_decode(p->buf, msg)) {
        p->len = 0;
        p->messages++;
        return 1;
    }
    p->bad_crc++;
    resync(p);
    return 0;
}
