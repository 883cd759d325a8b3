/*
 * cfk_net: the portable integer inference core of cfkit's LED-pretext FCN (C99, no heap, no floating point).
 *
 * It runs the network exported by `cfkit export` (the blob in model_int8.bin / model_int8.h) exactly as the
 * numpy reference `cfkit.deploy.intmodel.run_integer` does: uint8 activations, int8 weights, int32
 * accumulators, y = clip((k * acc + lambda) >> d) with a 64-bit intermediate. Activations are streamed in row
 * bands through small per-layer rings (see cfkit/deploy/memplan.py for the schedule), so a 320x320 frame
 * needs about 33 KB of activation memory instead of the 819 KB of the first layer's full output.
 *
 * Use:
 *   cfk_model_t model;                 (caller-owned; holds pointers into the blob, which must stay alive)
 *   cfk_session_t session;
 *   static uint8_t arena[ARENA];       (cfk_session_required_bytes tells ARENA; model_int8.h gives it too)
 *   cfk_model_load(&model, blob, size);
 *   cfk_session_init(&session, &model, band_rows, arena, sizeof arena);
 *   cfk_infer(&session, image, maps);  (image uint8 [H][W]; maps int32 [2][h][w])
 *   cfk_decode(&model, maps, &result);
 * On a multi-core cluster every core calls cfk_infer_core with its id and a barrier instead of cfk_infer.
 * Functions returning int return CFK_OK (0) or a negative cfk_status_t.
 */
#ifndef CFK_NET_H
#define CFK_NET_H

#include <stddef.h>
#include <stdint.h>

#define CFK_FORMAT_VERSION 1u
#define CFK_HEADER_SIZE 64u
#define CFK_MAX_LAYERS 16
#define CFK_MAX_TOTAL_CHANNELS 320
#define CFK_MAX_KERNEL 16u
#define CFK_MAX_SIDE 2048u /* keeps every size and the decoder's 32-bit LED sum in range */
#define CFK_MAX_REDUCTION 4096u
#define CFK_MAX_SHIFT 40u

typedef enum {
    CFK_OK = 0,
    CFK_ERR_ARG = -1,       /* a NULL pointer or a value out of range */
    CFK_ERR_TRUNCATED = -2, /* shorter than its header says */
    CFK_ERR_MAGIC = -3,     /* not a cfkit network blob */
    CFK_ERR_VERSION = -4,   /* another format version */
    CFK_ERR_CRC = -5,       /* CRC-32 mismatch: corrupt */
    CFK_ERR_LAYOUT = -6,    /* the layer table is inconsistent */
    CFK_ERR_LIMITS = -7,    /* beyond this core's fixed buffers or arithmetic bounds */
    CFK_ERR_ARENA = -8      /* the work arena is too small */
} cfk_status_t;

enum { CFK_LAYER_CONV = 1, CFK_LAYER_MAXPOOL = 2 };

typedef struct {
    uint8_t kind;          /* CFK_LAYER_CONV or CFK_LAYER_MAXPOOL */
    uint8_t kernel;
    uint8_t stride;
    uint8_t pad;
    uint8_t int32_out;     /* 1 for the output layer */
    uint8_t shift;         /* requantization shift d */
    uint16_t cin;
    uint16_t cout;
    uint16_t in_h, in_w, out_h, out_w;
    uint16_t param_index;  /* first channel of this layer in cfk_model_t.k / .lambda */
    const int8_t *weights; /* [cout][kernel][kernel][cin], inside the blob */
} cfk_layer_t;

typedef struct {
    uint32_t crc32;        /* of the blob, as in its header */
    uint32_t blob_size;
    uint16_t in_h, in_w, out_h, out_w, out_channels, n_layers;
    uint8_t logit_frac_bits;
    uint8_t stride;        /* input pixels per output cell */
    uint8_t variant;       /* 0 reference, 1 paper, 255 other */
    cfk_layer_t layers[CFK_MAX_LAYERS];
    int32_t k[CFK_MAX_TOTAL_CHANNELS];
    int64_t lambda[CFK_MAX_TOTAL_CHANNELS];
} cfk_model_t;

typedef struct {
    const cfk_model_t *model;
    uint8_t *ring[CFK_MAX_LAYERS];        /* output ring of each layer but the last */
    uint16_t ring_rows[CFK_MAX_LAYERS];   /* its capacity in rows */
    uint16_t band_rows;
    uint32_t arena_bytes;                 /* bytes of the arena the rings use */
    uint32_t steps;                       /* schedule steps per frame */
} cfk_session_t;

/* Where a frame's schedule stands: the last computed row of every layer. */
typedef struct {
    int16_t done[CFK_MAX_LAYERS];
} cfk_cursor_t;

/* One schedule step: rows first .. first + count - 1 of a layer's output. */
typedef struct {
    uint16_t layer;
    uint16_t first;
    uint16_t count;
} cfk_step_t;

/* What the GAP8 sends per frame (see cfkit.deploy.intmodel.FrameResult). */
typedef struct {
    uint16_t u_q4;           /* image column of the argmax cell's centre, 1/16 px */
    uint16_t v_q4;           /* image row, 1/16 px */
    uint16_t led_q16;        /* LED-on probability, 1/65535 */
    uint16_t confidence_q16; /* sigmoid of the position map's maximum, 1/65535 */
} cfk_result_t;

/* Peak memory of a session, bytes: everything live during a frame. */
typedef struct {
    uint32_t blob;   /* the network blob */
    uint32_t input;  /* the uint8 input frame */
    uint32_t arena;  /* the activation rings */
    uint32_t output; /* both int32 output maps */
    uint32_t state;  /* sizeof(cfk_model_t) + sizeof(cfk_session_t) */
    uint32_t total;
} cfk_memory_t;

typedef void (*cfk_barrier_fn)(void *arg);

const char *cfk_status_text(int status);
uint32_t cfk_crc32(const uint8_t *data, size_t size);
size_t cfk_model_struct_size(void);
size_t cfk_session_struct_size(void);

/* Parse and check a blob; the model keeps pointers into it. */
int cfk_model_load(cfk_model_t *model, const uint8_t *blob, size_t size);

/* Arena bytes a session with this band height needs (CFK_ERR_ARG if band_rows is out of range). */
int cfk_session_required_bytes(const cfk_model_t *model, unsigned band_rows, uint32_t *bytes);
int cfk_session_init(cfk_session_t *session, const cfk_model_t *model, unsigned band_rows,
                     uint8_t *arena, size_t arena_size);
void cfk_memory_report(const cfk_session_t *session, cfk_memory_t *report);

/* The schedule: cfk_cursor_next returns 1 and fills *step while steps remain, then 0. */
void cfk_cursor_init(cfk_cursor_t *cursor);
int cfk_cursor_next(const cfk_model_t *model, unsigned band_rows, cfk_cursor_t *cursor, cfk_step_t *step);

/* Core `core` of `cores` computes its share of one step (a pure function of core id and count). */
void cfk_step_run(const cfk_session_t *session, const cfk_step_t *step, const uint8_t *image, int32_t *maps,
                  unsigned core, unsigned cores);

/* A whole frame on one core. maps: int32 [out_channels][out_h][out_w]. */
int cfk_infer(const cfk_session_t *session, const uint8_t *image, int32_t *maps);

/* What each of `cores` cores runs for a frame; barrier(arg) must wait for all of them. */
void cfk_infer_core(const cfk_session_t *session, const uint8_t *image, int32_t *maps, unsigned core,
                    unsigned cores, cfk_barrier_fn barrier, void *arg);

/* Integer sigmoid of a fixed-point logit (logit * 2^frac_bits), 1/65535. */
uint16_t cfk_sigmoid_q16(int32_t logit, unsigned frac_bits);
void cfk_decode(const cfk_model_t *model, const int32_t *maps, cfk_result_t *result);

#endif /* CFK_NET_H */
