/* cfk_servo: see cfk_servo.h. Single precision throughout: the STM32F405's FPU has no doubles. */
#include "cfk_servo.h"

#include <math.h>

size_t cfk_servo_struct_size(void)
{
    return sizeof(cfk_servo_t);
}

void cfk_servo_default_params(cfk_servo_params_t *p)
{
    static const cfk_servo_params_t defaults = CFK_SERVO_DEFAULT_PARAMS;
    *p = defaults;
}

void cfk_servo_init(cfk_servo_t *s, const cfk_servo_params_t *params)
{
    s->params = *params;
    s->mode = CFK_SERVO_IDLE;
    s->have_valid = 0;
    s->yaw_hold = 0.0f;
    s->sin_yaw = 0.0f;
    s->cos_yaw = 1.0f;
    s->hold_x = s->hold_y = s->hold_z = 0.0f;
    s->engage_ms = 0;
    s->predictions = s->valid_predictions = 0;
    cfk_track_reset(&s->track, &s->params.track);
    s->held = 0;
    s->last_outcome = CFK_TRACK_IDLE;
}

void cfk_servo_set_params(cfk_servo_t *s, const cfk_servo_params_t *params)
{
    s->params = *params;
}

static void hold_here(cfk_servo_t *s, const cfk_servo_state_t *state)
{
    s->hold_x = state->x;
    s->hold_y = state->y;
    s->hold_z = state->z;
}

void cfk_servo_engage(cfk_servo_t *s, const cfk_servo_state_t *state)
{
    s->yaw_hold = state->yaw;
    s->sin_yaw = sinf(state->yaw);
    s->cos_yaw = cosf(state->yaw);
    hold_here(s, state);
    s->engage_ms = state->time_ms;
    s->have_valid = 0;
    s->predictions = s->valid_predictions = 0;
    cfk_track_reset(&s->track, &s->params.track);
    s->held = 0;
    s->last_outcome = CFK_TRACK_IDLE;
    s->mode = CFK_SERVO_HOVER;
}

void cfk_servo_disengage(cfk_servo_t *s)
{
    s->mode = CFK_SERVO_IDLE;
}

void cfk_servo_on_prediction(cfk_servo_t *s, const cfk_servo_prediction_t *prediction)
{
    const int confident = prediction->confidence >= s->params.min_confidence;
    s->predictions++;
    if (!s->params.tracker) {
        if (confident) {
            s->last_valid = *prediction;
            s->have_valid = 1;
            s->valid_predictions++;
        }
        return;
    }
    s->last_outcome = cfk_track_step(&s->track, &s->params.track, prediction->time_ms, prediction->u,
                                     prediction->v, confident);
    if (s->last_outcome == CFK_TRACK_ACCEPTED) {
        s->last_valid = *prediction;
        s->have_valid = 1;
        s->valid_predictions++;
        s->held = 0;
    } else if (s->last_outcome == CFK_TRACK_REJECTED) {
        s->held = 1;
    }
    if (s->last_outcome == CFK_TRACK_ACCEPTED || s->last_outcome == CFK_TRACK_COASTED) {
        /* Steer on the filter's point; the age stays that of the last accepted peak. */
        s->last_valid.u = s->track.axis[0].p;
        s->last_valid.v = s->track.axis[1].p;
    }
}

/* A prediction to steer on: the newest confident one, or with the tracker a confirmed track not held. */
static int steerable(const cfk_servo_t *s)
{
    if (!s->have_valid) {
        return 0;
    }
    return !s->params.tracker || (s->track.status == CFK_TRACK_CONFIRMED && !s->held);
}

static void clear(cfk_servo_setpoint_t *sp, uint8_t mode, uint8_t kind)
{
    sp->mode = mode;
    sp->kind = kind;
    sp->vx = sp->vy = sp->vz = 0.0f;
    sp->x = sp->y = sp->z = 0.0f;
    sp->yaw = 0.0f;
    sp->err_u = sp->err_v = 0.0f;
}

static void track(const cfk_servo_t *s, cfk_servo_setpoint_t *sp)
{
    const cfk_servo_params_t *p = &s->params;
    const float err_u = s->last_valid.u - p->target_u;
    const float err_v = s->last_valid.v - p->target_v;
    float lateral = -p->k_lateral * err_u;
    float up = -p->k_vertical * err_v;
    const float speed = sqrtf(lateral * lateral + up * up);
    if (speed > p->max_speed) {
        const float scale = p->max_speed / speed;
        lateral *= scale;
        up *= scale;
    }
    clear(sp, CFK_SERVO_TRACK, CFK_SP_VELOCITY);
    sp->vx = -s->sin_yaw * lateral;
    sp->vy = s->cos_yaw * lateral;
    sp->vz = up;
    sp->yaw = s->yaw_hold;
    sp->err_u = err_u;
    sp->err_v = err_v;
}

uint32_t cfk_servo_age_ms(const cfk_servo_t *s, uint32_t now_ms)
{
    /* Unsigned subtraction: correct across the 49-day wrap of the millisecond clock. */
    return now_ms - (s->have_valid ? s->last_valid.time_ms : s->engage_ms);
}

void cfk_servo_track_state(const cfk_servo_t *s, cfk_servo_track_state_t *out)
{
    const int tracking = s->track.status != CFK_TRACK_NONE;
    out->status = s->track.status;
    out->outcome = s->last_outcome;
    out->u = tracking ? s->track.axis[0].p : 0.0f;
    out->v = tracking ? s->track.axis[1].p : 0.0f;
}

void cfk_servo_update(cfk_servo_t *s, const cfk_servo_state_t *state, cfk_servo_setpoint_t *sp)
{
    const cfk_servo_params_t *p = &s->params;
    if (s->mode == CFK_SERVO_IDLE) {
        clear(sp, CFK_SERVO_IDLE, CFK_SP_NONE);
        return;
    }
    if (s->mode == CFK_SERVO_TRACK || s->mode == CFK_SERVO_HOVER) {
        const uint32_t age = cfk_servo_age_ms(s, state->time_ms);
        if (age > p->land_after_ms) {
            s->mode = CFK_SERVO_LAND;
            hold_here(s, state);
        } else if (steerable(s) && age <= p->hover_after_ms) {
            s->mode = CFK_SERVO_TRACK;
            track(s, sp);
            return;
        } else {
            if (s->mode != CFK_SERVO_HOVER) {
                hold_here(s, state);
            }
            s->mode = CFK_SERVO_HOVER;
            clear(sp, CFK_SERVO_HOVER, CFK_SP_POSITION);
            sp->x = s->hold_x;
            sp->y = s->hold_y;
            sp->z = s->hold_z;
            sp->yaw = s->yaw_hold;
            return;
        }
    }
    if (s->mode == CFK_SERVO_LAND && state->z <= p->landed_height) {
        s->mode = CFK_SERVO_LANDED;
    }
    if (s->mode == CFK_SERVO_LANDED) {
        clear(sp, CFK_SERVO_LANDED, CFK_SP_STOP);
        return;
    }
    clear(sp, CFK_SERVO_LAND, CFK_SP_DESCEND);
    sp->vz = -p->land_speed;
    sp->x = s->hold_x;
    sp->y = s->hold_y;
    sp->yaw = s->yaw_hold;
}

void cfk_servo_prediction_from_msg(const cfk_msg_t *msg, uint32_t now_ms, cfk_servo_prediction_t *pred)
{
    pred->time_ms = now_ms;
    pred->u = (float)msg->u_q4 / 16.0f;
    pred->v = (float)msg->v_q4 / 16.0f;
    pred->confidence = (float)msg->confidence_q16 / 65535.0f;
    pred->led = (float)msg->led_q16 / 65535.0f;
    pred->frame_id = msg->frame_id;
}
