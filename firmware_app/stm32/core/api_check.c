/*
 * Calls every public function of the STM32 core (cfk_servo.h, cfk_track.h, cfk_msg.h) once, so that any build (host,
 * Cortex-M4F) notices a broken API. Exit status 0 when every result is as expected; prints nothing.
 */
#include <stdint.h>

#include "cfk_msg.h"
#include "cfk_servo.h"
#include "cfk_track.h"

int main(void)
{
    static cfk_servo_t servo;
    static cfk_track_t track;
    cfk_track_params_t track_params;
    cfk_servo_params_t params;
    cfk_servo_state_t state = {1000u, 0.0f, 1.0f, 1.5f, 0.0f};
    cfk_servo_prediction_t prediction;
    cfk_servo_setpoint_t sp;
    cfk_servo_track_state_t track_state;
    cfk_msg_t msg = {7u, 200u * 16u, 160u * 16u, 30000u, 60000u}, back;
    cfk_msg_parser_t parser;
    uint8_t wire[CFK_MSG_SIZE];
    unsigned i, found = 0;
    int failures = 0;

    failures += cfk_servo_struct_size() != sizeof(cfk_servo_t);
    cfk_servo_default_params(&params);
    params.tracker = 0u; /* one prediction steers at once; the tracker is checked on its own below */
    cfk_servo_init(&servo, &params);
    cfk_servo_update(&servo, &state, &sp);
    failures += sp.kind != CFK_SP_NONE;
    cfk_servo_engage(&servo, &state);
    cfk_servo_update(&servo, &state, &sp);
    failures += sp.mode != CFK_SERVO_HOVER || sp.kind != CFK_SP_POSITION || sp.z != 1.5f;

    cfk_msg_encode(&msg, wire);
    cfk_msg_parser_init(&parser);
    for (i = 0; i < CFK_MSG_SIZE; i++) {
        found += (unsigned)cfk_msg_parser_feed(&parser, wire[i], &back);
    }
    failures += found != 1u || !cfk_msg_decode(wire, &back) || cfk_crc16(wire, 2u) == 0u;
    cfk_servo_prediction_from_msg(&back, 1010u, &prediction);
    cfk_servo_on_prediction(&servo, &prediction);
    state.time_ms = 1020u;
    cfk_servo_update(&servo, &state, &sp);
    /* 40 px right of centre at yaw 0: move right (-y), 0.16 m/s */
    failures += sp.mode != CFK_SERVO_TRACK || sp.vy > -0.15f || sp.vy < -0.17f || sp.vz != 0.0f;
    failures += cfk_servo_age_ms(&servo, 1020u) != 10u;
    cfk_servo_track_state(&servo, &track_state); /* the tracker off: no track */
    failures += track_state.status != CFK_TRACK_NONE || track_state.u != 0.0f;

    failures += cfk_track_struct_size() != sizeof(cfk_track_t);
    cfk_track_default_params(&track_params);
    track_params.confirm_frames = 2u;
    cfk_track_reset(&track, &track_params);
    failures += cfk_track_step(&track, &track_params, 0u, 100.0f, 100.0f, 1) != CFK_TRACK_ACQUIRING;
    failures += cfk_track_step(&track, &track_params, 50u, 101.0f, 100.0f, 1) != CFK_TRACK_ACCEPTED;
    /* 200 px away in 50 ms: far beyond the gate */
    failures += cfk_track_step(&track, &track_params, 100u, 300.0f, 100.0f, 1) != CFK_TRACK_REJECTED;
    failures += track.status != CFK_TRACK_CONFIRMED || track.axis[0].p > 110.0f;

    params.land_after_ms = 100u;
    cfk_servo_set_params(&servo, &params);
    state.time_ms = 2000u;
    cfk_servo_update(&servo, &state, &sp);
    failures += sp.mode != CFK_SERVO_LAND || sp.kind != CFK_SP_DESCEND;
    state.z = 0.05f;
    cfk_servo_update(&servo, &state, &sp);
    failures += sp.kind != CFK_SP_STOP;
    cfk_servo_disengage(&servo);
    cfk_servo_update(&servo, &state, &sp);
    failures += sp.mode != CFK_SERVO_IDLE;
    return failures == 0 ? 0 : 1;
}
