/* cfk_track: see cfk_track.h. Every expression matches cfkit/track/tracker.py operation for operation. */
#include "cfk_track.h"

size_t cfk_track_struct_size(void)
{
    return sizeof(cfk_track_t);
}

void cfk_track_default_params(cfk_track_params_t *params)
{
    static const cfk_track_params_t defaults = CFK_TRACK_DEFAULT_PARAMS;
    *params = defaults;
}

static void axis_start(cfk_track_axis_t *a, float position, const cfk_track_params_t *p)
{
    a->p = position;
    a->v = 0.0f;
    a->p00 = p->meas_noise * p->meas_noise;
    a->p01 = 0.0f;
    a->p11 = p->init_speed * p->init_speed;
}

void cfk_track_reset(cfk_track_t *t, const cfk_track_params_t *params)
{
    t->status = CFK_TRACK_NONE;
    t->hits = t->misses = 0;
    t->last_ms = 0;
    t->d2 = 0.0f;
    axis_start(&t->axis[0], 0.0f, params);
    axis_start(&t->axis[1], 0.0f, params);
}

static void axis_predict(cfk_track_axis_t *a, float dt, float q)
{
    const float dt2 = dt * dt;
    a->p = a->p + dt * a->v;
    a->p00 = a->p00 + dt * (a->p01 + a->p01 + dt * a->p11) + q * dt2 * dt / 3.0f;
    a->p01 = a->p01 + dt * a->p11 + q * dt2 / 2.0f;
    a->p11 = a->p11 + q * dt;
}

static void axis_update(cfk_track_axis_t *a, float y, float s)
{
    const float k0 = a->p00 / s;
    const float k1 = a->p01 / s;
    a->p = a->p + k0 * y;
    a->v = a->v + k1 * y;
    a->p11 = a->p11 - k1 * a->p01;
    a->p01 = a->p01 - k0 * a->p01;
    a->p00 = a->p00 - k0 * a->p00;
}

static uint8_t start(cfk_track_t *t, const cfk_track_params_t *p, uint32_t time_ms, float u, float v)
{
    axis_start(&t->axis[0], u, p);
    axis_start(&t->axis[1], v, p);
    t->last_ms = time_ms;
    t->hits = 1;
    t->misses = 0;
    if (t->hits >= p->confirm_frames) {
        t->status = CFK_TRACK_CONFIRMED;
        return CFK_TRACK_ACCEPTED;
    }
    t->status = CFK_TRACK_TENTATIVE;
    return CFK_TRACK_ACQUIRING;
}

static uint8_t miss(cfk_track_t *t, const cfk_track_params_t *p, uint8_t outcome)
{
    t->misses++;
    if (t->misses >= p->max_misses) {
        t->status = CFK_TRACK_NONE;
        return CFK_TRACK_DROPPED;
    }
    return outcome;
}

uint8_t cfk_track_step(cfk_track_t *t, const cfk_track_params_t *p, uint32_t time_ms, float u, float v,
                       int confident)
{
    cfk_track_axis_t *au = &t->axis[0], *av = &t->axis[1];
    float dt, r2, yu, yv, su, sv;
    if (t->status == CFK_TRACK_NONE) {
        return confident ? start(t, p, time_ms, u, v) : (uint8_t)CFK_TRACK_IDLE;
    }
    /* Unsigned subtraction: correct across the wrap of the millisecond clock. */
    dt = (float)(time_ms - t->last_ms) * 0.001f;
    t->last_ms = time_ms;
    axis_predict(au, dt, p->accel_psd);
    axis_predict(av, dt, p->accel_psd);
    if (!confident) {
        if (t->status == CFK_TRACK_TENTATIVE) { /* the peak did not persist */
            t->status = CFK_TRACK_NONE;
            return CFK_TRACK_IDLE;
        }
        return miss(t, p, CFK_TRACK_COASTED);
    }
    r2 = p->meas_noise * p->meas_noise;
    yu = u - au->p;
    yv = v - av->p;
    su = au->p00 + r2;
    sv = av->p00 + r2;
    t->d2 = yu * yu / su + yv * yv / sv;
    if (t->d2 > p->gate) {
        if (t->status == CFK_TRACK_TENTATIVE) { /* not the same peak: start again from this one */
            return start(t, p, time_ms, u, v);
        }
        return miss(t, p, CFK_TRACK_REJECTED);
    }
    axis_update(au, yu, su);
    axis_update(av, yv, sv);
    if (t->status == CFK_TRACK_TENTATIVE) {
        t->hits++;
        if (t->hits < p->confirm_frames) {
            return CFK_TRACK_ACQUIRING;
        }
        t->status = CFK_TRACK_CONFIRMED;
    }
    t->misses = 0;
    return CFK_TRACK_ACCEPTED;
}
