/*
 * cfkit visual-servo app (Crazyflie app layer): the thin platform layer around core/cfk_servo.c.
 *
 * - Receives the GAP8's per-frame results (cfk_msg, 16 bytes) over CPX (function APP, GAP8 -> STM32; the
 *   default) or, built with CFK_LINK_UART, as raw bytes on UART1 at 115200 baud.
 * - Runs the controller at 100 Hz on the state estimate (stateEstimate.x/y/z in m, yaw in degrees) and
 *   streams its setpoint to the commander at COMMANDER_PRIORITY_CRTP (which also stops the high-level
 *   planner while the app flies); setpoints are refreshed every tick, so the supervisor's 500 ms setpoint
 *   watchdog never fires while the app is engaged.
 * - Param cfkservo.enable: 1 engages (holding the current position and yaw), 0 disengages and relaxes the
 *   commander priority so that the high-level commander (e.g. a host-commanded landing) takes over again.
 *
 * Params (group cfkservo): enable, klat, kvert [(m/s)/px], vmax [m/s], tu, tv [px], minconf, hoverms,
 * landms [ms], landv [m/s], landz [m]; the tracker (cfk_track.h): track (1 on, 0 off), trnoise [px],
 * tracc [px^2/s^3], trvel [px/s], trgate [chi-square], trmiss (K), trconf (N). Logs (group cfkservo): mode (0 idle, 1 track, 2 hover, 3 land,
 * 4 landed), erru, errv [px], vx, vy, vz [m/s], conf, led, age [ms since the last confident prediction;
 * with the tracker, accepted],
 * frames (results received), badcrc (UART frames with a bad CRC); the tracker's tstat (0 none, 1 tentative,
 * 2 confirmed), tout (the newest prediction's cfk_track_outcome_t), tru, trv [px, the filter's point].
 *
 * Not compiled or run by cfkit's tests: it needs the crazyflie-firmware tree (see docs/deploy.md).
 */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "FreeRTOS.h"
#include "queue.h"
#include "task.h"

#include "app.h"
#include "commander.h"
#include "log.h"
#include "param.h"
#include "stabilizer_types.h"

#ifdef CFK_LINK_UART
#include "uart1.h"
#else
#include "cpx.h"
#endif

#define DEBUG_MODULE "CFKSERVO"
#include "debug.h"

#include "cfk_msg.h"
#include "cfk_servo.h"

#define CONTROL_PERIOD_MS 10u
#define QUEUE_LENGTH 4u
#define RAD_PER_DEG 0.017453292519943295f
#define DEG_PER_RAD 57.29577951308232f

typedef struct {
    cfk_msg_t msg;
    uint32_t arrival_ms;
} stamped_msg_t;

static cfk_servo_t servo;
static cfk_servo_params_t params = CFK_SERVO_DEFAULT_PARAMS; /* settable before appMain runs */
static uint8_t enable;

/* Results travel from the CPX task (or the UART poll) to the control loop through a static queue. */
static StaticQueue_t queue_state;
static uint8_t queue_storage[QUEUE_LENGTH * sizeof(stamped_msg_t)];
static QueueHandle_t queue;

/* Log variables. */
static uint8_t log_mode;
static float log_err_u, log_err_v, log_vx, log_vy, log_vz, log_conf, log_led;
static uint32_t log_age_ms, log_frames, log_bad_crc;
static cfk_servo_track_state_t log_track;

static uint32_t now_ms(void)
{
    return T2M(xTaskGetTickCount());
}

#ifdef CFK_LINK_UART
static cfk_msg_parser_t parser;

static void poll_uart(void)
{
    uint8_t byte;
    stamped_msg_t item;
    while (uart1GetDataWithTimeout(&byte, 0)) {
        if (cfk_msg_parser_feed(&parser, byte, &item.msg)) {
            item.arrival_ms = now_ms();
            xQueueSend(queue, &item, 0);
        }
    }
    log_bad_crc = parser.bad_crc;
}
#else
/* Called by the CPX task for every APP packet addressed to the STM32: copy and return. */
static void on_cpx_packet(const CPXPacket_t *packet)
{
    stamped_msg_t item;
    if (packet->dataLength != CFK_MSG_SIZE || !cfk_msg_decode(packet->data, &item.msg)) {
        log_bad_crc++;
        return;
    }
    item.arrival_ms = now_ms();
    xQueueSend(queue, &item, 0);
}
#endif

static void read_state(cfk_servo_state_t *state, const logVarId_t ids[4])
{
    state->time_ms = now_ms();
    state->x = logGetFloat(ids[0]);
    state->y = logGetFloat(ids[1]);
    state->z = logGetFloat(ids[2]);
    state->yaw = logGetFloat(ids[3]) * RAD_PER_DEG;
}

static void to_commander(const cfk_servo_setpoint_t *c, setpoint_t *sp)
{
    memset(sp, 0, sizeof *sp); /* all modes disabled, thrust 0: CFK_SP_STOP stops the motors */
    sp->velocity_body = false; /* world frame */
    if (c->kind == CFK_SP_STOP) {
        return;
    }
    sp->mode.yaw = modeAbs;
    sp->attitude.yaw = c->yaw * DEG_PER_RAD;
    switch (c->kind) {
    case CFK_SP_VELOCITY:
        sp->mode.x = sp->mode.y = sp->mode.z = modeVelocity;
        sp->velocity.x = c->vx;
        sp->velocity.y = c->vy;
        sp->velocity.z = c->vz;
        break;
    case CFK_SP_POSITION:
        sp->mode.x = sp->mode.y = sp->mode.z = modeAbs;
        sp->position.x = c->x;
        sp->position.y = c->y;
        sp->position.z = c->z;
        break;
    default: /* CFK_SP_DESCEND: hold x, y, sink at vz */
        sp->mode.x = sp->mode.y = modeAbs;
        sp->mode.z = modeVelocity;
        sp->position.x = c->x;
        sp->position.y = c->y;
        sp->velocity.z = c->vz;
        break;
    }
}

void appMain(void)
{
    logVarId_t ids[4];
    cfk_servo_state_t state;
    cfk_servo_prediction_t prediction;
    cfk_servo_setpoint_t command;
    stamped_msg_t item;
    setpoint_t setpoint;
    uint8_t engaged = 0;
    TickType_t wake = xTaskGetTickCount();

    ids[0] = logGetVarId("stateEstimate", "x");
    ids[1] = logGetVarId("stateEstimate", "y");
    ids[2] = logGetVarId("stateEstimate", "z");
    ids[3] = logGetVarId("stateEstimate", "yaw");
    queue = xQueueCreateStatic(QUEUE_LENGTH, sizeof(stamped_msg_t), queue_storage, &queue_state);
    cfk_servo_init(&servo, &params);
#ifdef CFK_LINK_UART
    cfk_msg_parser_init(&parser);
    uart1Init(115200);
#else
    cpxRegisterAppMessageHandler(on_cpx_packet);
#endif
    DEBUG_PRINT("cfkit servo app ready (set cfkservo.enable=1 to engage)\n");

    for (;;) {
        vTaskDelayUntil(&wake, M2T(CONTROL_PERIOD_MS));
#ifdef CFK_LINK_UART
        poll_uart();
#endif
        read_state(&state, ids);
        cfk_servo_set_params(&servo, &params); /* the param system may have changed them */
        if (enable && !engaged) {
            cfk_servo_engage(&servo, &state);
            engaged = 1;
        } else if (!enable && engaged) {
            cfk_servo_disengage(&servo);
            commanderRelaxPriority();
            engaged = 0;
        }
        while (xQueueReceive(queue, &item, 0) == pdTRUE) {
            cfk_servo_prediction_from_msg(&item.msg, item.arrival_ms, &prediction);
            cfk_servo_on_prediction(&servo, &prediction);
            log_frames++;
            log_conf = prediction.confidence;
            log_led = prediction.led;
        }
        cfk_servo_update(&servo, &state, &command);
        if (command.kind != CFK_SP_NONE) {
            to_commander(&command, &setpoint);
            commanderSetSetpoint(&setpoint, COMMANDER_PRIORITY_CRTP);
        }
        log_mode = command.mode;
        log_err_u = command.err_u;
        log_err_v = command.err_v;
        log_vx = command.vx;
        log_vy = command.vy;
        log_vz = command.vz;
        log_age_ms = cfk_servo_age_ms(&servo, state.time_ms);
        cfk_servo_track_state(&servo, &log_track);
    }
}

PARAM_GROUP_START(cfkservo)
PARAM_ADD(PARAM_UINT8, enable, &enable)
PARAM_ADD(PARAM_FLOAT, klat, &params.k_lateral)
PARAM_ADD(PARAM_FLOAT, kvert, &params.k_vertical)
PARAM_ADD(PARAM_FLOAT, vmax, &params.max_speed)
PARAM_ADD(PARAM_FLOAT, tu, &params.target_u)
PARAM_ADD(PARAM_FLOAT, tv, &params.target_v)
PARAM_ADD(PARAM_FLOAT, minconf, &params.min_confidence)
PARAM_ADD(PARAM_UINT32, hoverms, &params.hover_after_ms)
PARAM_ADD(PARAM_UINT32, landms, &params.land_after_ms)
PARAM_ADD(PARAM_FLOAT, landv, &params.land_speed)
PARAM_ADD(PARAM_FLOAT, landz, &params.landed_height)
PARAM_ADD(PARAM_UINT8, track, &params.tracker)
PARAM_ADD(PARAM_FLOAT, trnoise, &params.track.meas_noise)
PARAM_ADD(PARAM_FLOAT, tracc, &params.track.accel_psd)
PARAM_ADD(PARAM_FLOAT, trvel, &params.track.init_speed)
PARAM_ADD(PARAM_FLOAT, trgate, &params.track.gate)
PARAM_ADD(PARAM_UINT32, trmiss, &params.track.max_misses)
PARAM_ADD(PARAM_UINT32, trconf, &params.track.confirm_frames)
PARAM_GROUP_STOP(cfkservo)

LOG_GROUP_START(cfkservo)
LOG_ADD(LOG_UINT8, mode, &log_mode)
LOG_ADD(LOG_FLOAT, erru, &log_err_u)
LOG_ADD(LOG_FLOAT, errv, &log_err_v)
LOG_ADD(LOG_FLOAT, vx, &log_vx)
LOG_ADD(LOG_FLOAT, vy, &log_vy)
LOG_ADD(LOG_FLOAT, vz, &log_vz)
LOG_ADD(LOG_FLOAT, conf, &log_conf)
LOG_ADD(LOG_FLOAT, led, &log_led)
LOG_ADD(LOG_UINT32, age, &log_age_ms)
LOG_ADD(LOG_UINT32, frames, &log_frames)
LOG_ADD(LOG_UINT32, badcrc, &log_bad_crc)
LOG_ADD(LOG_UINT8, tstat, &log_track.status)
LOG_ADD(LOG_UINT8, tout, &log_track.outcome)
LOG_ADD(LOG_FLOAT, tru, &log_track.u)
LOG_ADD(LOG_FLOAT, trv, &log_track.v)
LOG_GROUP_STOP(cfkservo)
