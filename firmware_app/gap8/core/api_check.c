/*
 * Calls every public function of the GAP8 core (cfk_net.h, cfk_msg.h) once, on a one-layer network it builds
 * itself, so that any build (host, rv32imc, GAP8) notices a broken API. Exit status 0 when every result is
 * as expected; prints nothing, so it also runs where there is no stdout.
 */
#include <stddef.h>
#include <stdint.h>

#include "cfk_msg.h"
#include "cfk_net.h"

#define SIDE 8u
#define BLOB_SIZE (CFK_HEADER_SIZE + 32u + 8u + 8u + 16u)

static uint8_t blob[BLOB_SIZE];
static uint8_t arena[64];
static uint8_t image[SIDE * SIDE];
static int32_t maps[2u * SIDE * SIDE];

static void put16(uint8_t *p, unsigned v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
}

static void put32(uint8_t *p, uint32_t v)
{
    put16(p, (unsigned)(v & 0xFFFFu));
    put16(p + 2, (unsigned)(v >> 16));
}

/* One 1x1 convolution, 1 -> 2 channels, on an 8x8 frame: map c = (w[c] * x * k[c] + lambda[c]) >> 0. */
static void build_blob(void)
{
    uint8_t *h = blob, *payload = blob + CFK_HEADER_SIZE, *e = payload;
    unsigned i;
    for (i = 0; i < BLOB_SIZE; i++) {
        blob[i] = 0;
    }
    h[0] = 'C';
    h[1] = 'F';
    h[2] = 'K';
    h[3] = 'N';
    put16(h + 4, CFK_FORMAT_VERSION);
    put16(h + 6, CFK_HEADER_SIZE);
    put32(h + 8, BLOB_SIZE - CFK_HEADER_SIZE);
    put16(h + 16, SIDE);
    put16(h + 18, SIDE);
    put16(h + 20, SIDE);
    put16(h + 22, SIDE);
    put16(h + 24, 2u);
    put16(h + 26, 1u);
    h[28] = 10u; /* logit fraction bits */
    h[29] = 1u;  /* stride */
    e[0] = CFK_LAYER_CONV;
    e[1] = 1u; /* kernel */
    e[2] = 1u; /* stride */
    e[4] = 1u; /* int32 output */
    put16(e + 8, 1u);
    put16(e + 10, 2u);
    put16(e + 12, SIDE);
    put16(e + 14, SIDE);
    put16(e + 16, SIDE);
    put16(e + 18, SIDE);
    put32(e + 20, 32u);
    put32(e + 24, 40u);
    put32(e + 28, 48u);
    payload[32] = 3u;    /* w[0] = 3 */
    payload[33] = 0xFEu; /* w[1] = -2 */
    put32(payload + 40, 1u);
    put32(payload + 44, 1u);
    put32(payload + 48, 5u);            /* lambda[0] = 5 */
    put32(payload + 56, 0xFFFFFFF9u);   /* lambda[1] = -7 (int64, both words) */
    put32(payload + 60, 0xFFFFFFFFu);
    put32(h + 12, cfk_crc32(blob + 16, BLOB_SIZE - 16u));
}

static void no_barrier(void *arg)
{
    (void)arg;
}

int main(void)
{
    static cfk_model_t model;
    static cfk_session_t session;
    cfk_cursor_t cursor;
    cfk_step_t step;
    cfk_result_t result;
    cfk_memory_t memory;
    cfk_msg_t msg = {123456u, 2600u, 1400u, 40000u, 65000u}, back;
    cfk_msg_parser_t parser;
    uint8_t wire[CFK_MSG_SIZE];
    unsigned i, found = 0, steps = 0;
    uint32_t need = 1u;
    int failures = 0;

    build_blob();
    for (i = 0; i < SIDE * SIDE; i++) {
        image[i] = (uint8_t)(i * 3u);
    }
    failures += cfk_model_load(&model, blob, BLOB_SIZE) != CFK_OK;
    failures += cfk_session_required_bytes(&model, 1u, &need) != CFK_OK || need != 0u; /* no ring */
    failures += cfk_session_required_bytes(&model, SIDE + 1u, &need) != CFK_ERR_ARG;
    failures += cfk_session_init(&session, &model, 1u, arena, sizeof arena) != CFK_OK;
    failures += cfk_infer(&session, image, maps) != CFK_OK;
    failures += maps[5] != 3 * 15 + 5 || maps[SIDE * SIDE + 5] != -2 * 15 - 7;
    cfk_cursor_init(&cursor);
    while (cfk_cursor_next(&model, 1u, &cursor, &step)) {
        cfk_step_run(&session, &step, image, maps, 0u, 2u);
        cfk_step_run(&session, &step, image, maps, 1u, 2u);
        steps++;
    }
    failures += steps != SIDE || steps != session.steps;
    cfk_infer_core(&session, image, maps, 0u, 1u, no_barrier, 0);
    cfk_decode(&model, maps, &result);
    failures += result.u_q4 != (SIDE - 1u) * 16u || result.v_q4 != (SIDE - 1u) * 16u; /* brightest pixel */
    failures += cfk_sigmoid_q16(0, 10u) != 32768u || cfk_sigmoid_q16(INT32_MAX, 10u) != 65535u;
    cfk_memory_report(&session, &memory);
    failures += memory.total != memory.blob + memory.input + memory.arena + memory.output + memory.state;
    failures += memory.state != cfk_model_struct_size() + cfk_session_struct_size();
    failures += cfk_status_text(CFK_ERR_CRC)[0] == '\0';
    blob[BLOB_SIZE - 1u] ^= 1u;
    failures += cfk_model_load(&model, blob, BLOB_SIZE) != CFK_ERR_CRC;

    cfk_msg_encode(&msg, wire);
    failures += !cfk_msg_decode(wire, &back) || back.frame_id != msg.frame_id || back.u_q4 != msg.u_q4;
    failures += cfk_crc16((const uint8_t *)"123456789", 9u) != 0x29B1u; /* the CRC's check value */
    cfk_msg_parser_init(&parser);
    failures += cfk_msg_parser_feed(&parser, 0x00u, &back); /* garbage first */
    for (i = 0; i < CFK_MSG_SIZE; i++) {
        found += (unsigned)cfk_msg_parser_feed(&parser, wire[i], &back);
    }
    failures += found != 1u || parser.skipped_bytes != 1u || back.v_q4 != msg.v_q4;
    return failures == 0 ? 0 : 1;
}
