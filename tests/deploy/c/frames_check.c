/*
 * Runs the GAP8 core on the frames of a generated frames_data.h (blob from `cfkit export`'s header writer,
 * frames, and the CRC-32 of the numpy reference's maps and its decoded results) and exits 0 when every
 * frame matches bit for bit. Built for the host and for RV32IMC (run under QEMU) by tests/deploy/test_cross.py.
 */
#include <stdint.h>
#include <stdio.h>

#include "cfk_net.h"
#include "frames_data.h"

static cfk_model_t model;
static cfk_session_t session;
static uint8_t arena[CFK_MODEL_ARENA_BYTES + 8u];
static int32_t maps[CFK_MODEL_OUT_CHANNELS * CFK_MODEL_OUT_HEIGHT * CFK_MODEL_OUT_WIDTH];
static uint8_t bytes[sizeof maps];

int main(void)
{
    cfk_result_t r;
    unsigned i, j, bad = 0;
    int status = cfk_model_load(&model, cfk_model_blob, CFK_MODEL_BLOB_SIZE);
    if (status == CFK_OK) {
        status = cfk_session_init(&session, &model, CFK_MODEL_BAND_ROWS, arena, sizeof arena);
    }
    if (status != CFK_OK) {
        printf("error %s\n", cfk_status_text(status));
        return 2;
    }
    for (i = 0; i < FRAME_COUNT; i++) {
        cfk_infer(&session, frames[i], maps);
        /* little-endian bytes of the maps, as numpy's '<i4' tobytes(), whatever the target's byte order */
        for (j = 0; j < sizeof maps / 4u; j++) {
            uint32_t v = (uint32_t)maps[j];
            bytes[4u * j] = (uint8_t)(v & 0xFFu);
            bytes[4u * j + 1u] = (uint8_t)((v >> 8) & 0xFFu);
            bytes[4u * j + 2u] = (uint8_t)((v >> 16) & 0xFFu);
            bytes[4u * j + 3u] = (uint8_t)(v >> 24);
        }
        cfk_decode(&model, maps, &r);
        if (cfk_crc32(bytes, sizeof bytes) != expected_crc[i] || r.u_q4 != expected[i][0]
            || r.v_q4 != expected[i][1] || r.led_q16 != expected[i][2] || r.confidence_q16 != expected[i][3]) {
            printf("frame %u differs\n", i);
            bad++;
        }
    }
    printf("frames %u mismatches %u state_bytes %u\n", (unsigned)FRAME_COUNT, bad,
           (unsigned)(cfk_model_struct_size() + cfk_session_struct_size()));
    return bad == 0u ? 0 : 1;
}
