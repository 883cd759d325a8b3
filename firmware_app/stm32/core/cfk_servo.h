/*
 * cfk_servo: the observer's visual-servo controller (paper section V-E), portable C99, no heap.
 * The Python twin is cfkit/track/servo.py; both are checked on firmware_app/stm32/test_vectors/servo.json.
 *
 * From the GAP8's predictions it keeps the target on an image point by moving the observer on the plane
 * orthogonal to its camera axis, at the yaw it had when engaged:
 *   err_u = u - target_u, err_v = v - target_v                      (px; right, down positive)
 *   v_lat = -k_lateral * err_u  (body +y, left)   v_up = -k_vertical * err_v  (world +z)
 *   (v_lat, v_up) clamped to max_speed as a vector
 *   vx = -sin(yaw_hold) v_lat, vy = cos(yaw_hold) v_lat, vz = v_up (world frame, m/s), yaw = yaw_hold
 * States: IDLE -> engage -> HOVER <-> TRACK (a prediction with confidence >= min_confidence at most
 * hover_after_ms old) -> LAND (none for land_after_ms: hold x, y, descend) -> LANDED (z <= landed_height:
 * stop). Positions m and yaw rad in the world frame; times ms of a wrapping uint32 clock.
 * With params.tracker set, the predictions go through the tracker of cfk_track.h: the servo steers on the
 * filter's image point, counts only a confirmed track's accepted peaks as seeing the target, and holds its
 * position (HOVER) from a peak beyond the gate until the track accepts one again, instead of chasing it.
 */
#ifndef CFK_SERVO_H
#define CFK_SERVO_H

#include <stddef.h>
#include <stdint.h>

#include "cfk_msg.h"
#include "cfk_track.h"

typedef enum {
    CFK_SERVO_IDLE = 0,
    CFK_SERVO_TRACK = 1,
    CFK_SERVO_HOVER = 2,
    CFK_SERVO_LAND = 3,
    CFK_SERVO_LANDED = 4
} cfk_servo_mode_t;

typedef enum {
    CFK_SP_NONE = 0,     /* command nothing */
    CFK_SP_VELOCITY = 1, /* vx, vy, vz, yaw absolute */
    CFK_SP_POSITION = 2, /* x, y, z, yaw absolute */
    CFK_SP_DESCEND = 3,  /* x, y absolute, vz velocity, yaw absolute */
    CFK_SP_STOP = 4      /* motors off */
} cfk_servo_kind_t;

typedef struct {
    float k_lateral;       /* (m/s)/px */
    float k_vertical;      /* (m/s)/px */
    float max_speed;       /* m/s, in the image plane */
    float target_u;        /* px */
    float target_v;        /* px */
    float min_confidence;  /* 0..1 */
    uint32_t hover_after_ms;
    uint32_t land_after_ms;
    float land_speed;      /* m/s */
    float landed_height;   /* m */
    uint8_t tracker;       /* 1: steer on cfk_track's filter, 0: on the newest confident peak */
    cfk_track_params_t track;
} cfk_servo_params_t;

typedef struct {
    uint32_t time_ms;
    float x, y, z;  /* m, world */
    float yaw;      /* rad, world */
} cfk_servo_state_t;

typedef struct {
    uint32_t time_ms;  /* arrival, the STM32's clock */
    float u, v;        /* px */
    float confidence;  /* 0..1 */
    float led;         /* LED-on probability 0..1 */
    uint32_t frame_id;
} cfk_servo_prediction_t;

typedef struct {
    uint8_t mode;  /* cfk_servo_mode_t after this update */
    uint8_t kind;  /* cfk_servo_kind_t */
    float vx, vy, vz;  /* m/s, world */
    float x, y, z;     /* m, world */
    float yaw;         /* rad, world */
    float err_u, err_v; /* px */
} cfk_servo_setpoint_t;

typedef struct {
    cfk_servo_params_t params;
    uint8_t mode;
    uint8_t have_valid;
    float yaw_hold, sin_yaw, cos_yaw;
    float hold_x, hold_y, hold_z;
    uint32_t engage_ms;
    cfk_servo_prediction_t last_valid;
    uint32_t predictions;       /* received since engage */
    uint32_t valid_predictions; /* of which confident (with the tracker: accepted) */
    cfk_track_t track;
    uint8_t held;               /* the tracker rejected the newest confident peak: hold, do not chase */
    uint8_t last_outcome;       /* cfk_track_outcome_t of the newest prediction */
} cfk_servo_t;

/* The tracker's part of the servo's state (the app's tstat, tout, tru, trv logs). */
typedef struct {
    uint8_t status;  /* cfk_track_status_t */
    uint8_t outcome; /* cfk_track_outcome_t of the newest prediction */
    float u, v;      /* the filter's image point, px (0 without a track) */
} cfk_servo_track_state_t;

/* The defaults of cfkit.track.servo.ServoParams, as an initializer for static parameter blocks. */
#define CFK_SERVO_DEFAULT_PARAMS \
    {0.004f, 0.004f, 0.5f, 160.0f, 160.0f, 0.2f, 750u, 5000u, 0.3f, 0.1f, 0u, CFK_TRACK_DEFAULT_PARAMS}

size_t cfk_servo_struct_size(void);
void cfk_servo_default_params(cfk_servo_params_t *params);
void cfk_servo_init(cfk_servo_t *servo, const cfk_servo_params_t *params);
void cfk_servo_set_params(cfk_servo_t *servo, const cfk_servo_params_t *params);
void cfk_servo_engage(cfk_servo_t *servo, const cfk_servo_state_t *state);
void cfk_servo_disengage(cfk_servo_t *servo);
void cfk_servo_on_prediction(cfk_servo_t *servo, const cfk_servo_prediction_t *prediction);
void cfk_servo_update(cfk_servo_t *servo, const cfk_servo_state_t *state, cfk_servo_setpoint_t *setpoint);
/* ms from the newest confident prediction (with the tracker: accepted one), or from engage, to now_ms. */
uint32_t cfk_servo_age_ms(const cfk_servo_t *servo, uint32_t now_ms);
/* The tracker's track and the newest prediction's outcome. */
void cfk_servo_track_state(const cfk_servo_t *servo, cfk_servo_track_state_t *out);
/* The prediction a GAP8 message carries, received at now_ms. */
void cfk_servo_prediction_from_msg(const cfk_msg_t *msg, uint32_t now_ms, cfk_servo_prediction_t *prediction);

#endif /* CFK_SERVO_H */
