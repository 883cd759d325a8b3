/*
 * cfk_track: tracking by detection on the GAP8's peaks, portable C99, no heap, single precision.
 * The Python twin is cfkit/track/tracker.py (the same float operations in the same order); both are checked
 * on firmware_app/stm32/test_vectors/track.json.
 *
 * A constant-velocity Kalman filter on the target's image point: per axis (u and v are independent, so the
 * 4 x 4 covariance is two 2 x 2 blocks) position p (px), velocity v (px/s), covariance P00, P01, P11, white-noise
 * acceleration of spectral density q (px^2/s^3), measurement noise r (px):
 *   predict  p += dt v; P00 += dt (2 P01 + dt P11) + q dt^3/3; P01 += dt P11 + q dt^2/2; P11 += q dt
 *   update   y = z - p, S = P00 + r^2, K = (P00, P01) / S; p += K0 y; v += K1 y; P -= K (P00, P01)
 * Gate: y_u^2/S_u + y_v^2/S_v <= gate (chi-square 0.95, 2 dof: 5.99). A confirmed track predicts only on an
 * unconfident frame (coasted) or a peak beyond the gate (rejected) and is dropped after max_misses of them in a
 * row; a new track is confirmed after confirm_frames confident peaks in a row, each inside the gate of the last.
 * Times: ms of a wrapping uint32 clock.
 */
#ifndef CFK_TRACK_H
#define CFK_TRACK_H

#include <stddef.h>
#include <stdint.h>

typedef enum {
    CFK_TRACK_IDLE = 0,      /* no track, peak not confident */
    CFK_TRACK_ACQUIRING = 1, /* the peak fed a tentative track */
    CFK_TRACK_ACCEPTED = 2,  /* the confirmed track took the peak (also the confirming frame) */
    CFK_TRACK_COASTED = 3,   /* confirmed, peak not confident: predicted only (a miss) */
    CFK_TRACK_REJECTED = 4,  /* confirmed, confident peak beyond the gate: predicted only (a miss) */
    CFK_TRACK_DROPPED = 5    /* the max_misses-th miss in a row: no track */
} cfk_track_outcome_t;

typedef enum {
    CFK_TRACK_NONE = 0,
    CFK_TRACK_TENTATIVE = 1,
    CFK_TRACK_CONFIRMED = 2
} cfk_track_status_t;

typedef struct {
    float meas_noise;        /* r, px per axis */
    float accel_psd;         /* q, px^2/s^3 */
    float init_speed;        /* velocity std of a new track, px/s */
    float gate;              /* chi-square bound on the squared Mahalanobis distance */
    uint32_t max_misses;     /* K */
    uint32_t confirm_frames; /* N */
} cfk_track_params_t;

typedef struct {
    float p, v;          /* px, px/s */
    float p00, p01, p11; /* px^2, px^2/s, px^2/s^2 */
} cfk_track_axis_t;

typedef struct {
    uint8_t status; /* cfk_track_status_t */
    uint32_t hits;   /* confident peaks in a row of a tentative track */
    uint32_t misses; /* misses in a row of a confirmed track */
    uint32_t last_ms;
    float d2;        /* squared Mahalanobis distance of the newest gated peak */
    cfk_track_axis_t axis[2]; /* u, v */
} cfk_track_t;

/* The defaults of cfkit.track.tracker.TrackerParams, as an initializer. */
#define CFK_TRACK_DEFAULT_PARAMS {10.0f, 30000.0f, 100.0f, 5.99f, 5u, 3u}

size_t cfk_track_struct_size(void);
void cfk_track_default_params(cfk_track_params_t *params);
void cfk_track_reset(cfk_track_t *track, const cfk_track_params_t *params);
/* One network result arriving at time_ms; returns a cfk_track_outcome_t. */
uint8_t cfk_track_step(cfk_track_t *track, const cfk_track_params_t *params, uint32_t time_ms, float u, float v,
                       int confident);

#endif /* CFK_TRACK_H */
