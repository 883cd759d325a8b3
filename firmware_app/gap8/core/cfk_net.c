/*
 * cfk_net: blob loader, row-band schedule, integer layers and decoding. See cfk_net.h.
 * Every integer the core computes is specified by cfkit/deploy/intmodel.py and cfkit/deploy/memplan.py.
 */
#include "cfk_net.h"

#include "cfk_intrin.h"
#include "cfk_sigmoid_lut.h"

#define LAYER_ENTRY_SIZE 32u
#define FLAG_INT32_OUT 1u
#define MAX_ABS_LAMBDA (((int64_t)1) << 60)

static uint16_t rd16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static int32_t rd_i32(const uint8_t *p)
{
    uint32_t v = rd32(p);
    /* Two's complement without relying on an implementation-defined unsigned -> signed conversion. */
    return (v & 0x80000000u) ? -(int32_t)(~v) - 1 : (int32_t)v;
}

static int64_t rd64(const uint8_t *p)
{
    uint64_t v = (uint64_t)rd32(p) | ((uint64_t)rd32(p + 4) << 32);
    if (v & ((uint64_t)1 << 63)) {
        return -(int64_t)(~v) - 1;
    }
    return (int64_t)v;
}

const char *cfk_status_text(int status)
{
    switch (status) {
    case CFK_OK: return "ok";
    case CFK_ERR_ARG: return "invalid argument";
    case CFK_ERR_TRUNCATED: return "blob truncated";
    case CFK_ERR_MAGIC: return "not a cfkit network blob";
    case CFK_ERR_VERSION: return "unsupported blob format version";
    case CFK_ERR_CRC: return "blob CRC-32 mismatch (corrupt)";
    case CFK_ERR_LAYOUT: return "inconsistent layer table";
    case CFK_ERR_LIMITS: return "network exceeds the core's limits";
    case CFK_ERR_ARENA: return "work arena too small";
    default: return "unknown status";
    }
}

uint32_t cfk_crc32(const uint8_t *data, size_t size)
{
    /* Bitwise CRC-32 (IEEE 802.3, reflected, as zlib.crc32): no 1 KB table in L2 for a check run once. */
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    unsigned bit;
    for (i = 0; i < size; i++) {
        crc ^= data[i];
        for (bit = 0; bit < 8u; bit++) {
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
        }
    }
    return ~crc;
}

size_t cfk_model_struct_size(void)
{
    return sizeof(cfk_model_t);
}

size_t cfk_session_struct_size(void)
{
    return sizeof(cfk_session_t);
}

static unsigned out_len(unsigned size, unsigned kernel, unsigned stride, unsigned pad)
{
    if (size + 2u * pad < kernel) {
        return 0u;
    }
    return (size + 2u * pad - kernel) / stride + 1u;
}

static int section_ok(uint32_t offset, uint32_t size, uint32_t payload_size)
{
    return (offset % 8u) == 0u && offset <= payload_size && size <= payload_size - offset;
}

static int load_layer(cfk_model_t *m, unsigned index, const uint8_t *payload, uint32_t payload_size,
                      unsigned *channels)
{
    const uint8_t *e = payload + index * LAYER_ENTRY_SIZE;
    cfk_layer_t *l = &m->layers[index];
    uint32_t w_at, k_at, lam_at, n_weights, c;
    l->kind = e[0];
    l->kernel = e[1];
    l->stride = e[2];
    l->pad = e[3];
    l->int32_out = (uint8_t)(e[4] & FLAG_INT32_OUT);
    l->shift = e[5];
    l->cin = rd16(e + 8);
    l->cout = rd16(e + 10);
    l->in_h = rd16(e + 12);
    l->in_w = rd16(e + 14);
    l->out_h = rd16(e + 16);
    l->out_w = rd16(e + 18);
    l->weights = 0;
    l->param_index = (uint16_t)*channels;
    if (l->kernel == 0u || l->stride == 0u || l->pad >= l->kernel || l->cin == 0u || l->cout == 0u) {
        return CFK_ERR_LAYOUT;
    }
    if (l->kernel > CFK_MAX_KERNEL || l->in_h > CFK_MAX_SIDE || l->in_w > CFK_MAX_SIDE) {
        return CFK_ERR_LIMITS;
    }
    if (l->out_h == 0u || l->out_w == 0u || l->out_h != out_len(l->in_h, l->kernel, l->stride, l->pad)
        || l->out_w != out_len(l->in_w, l->kernel, l->stride, l->pad)) {
        return CFK_ERR_LAYOUT;
    }
    if (index > 0u) {
        const cfk_layer_t *p = &m->layers[index - 1u];
        if (l->in_h != p->out_h || l->in_w != p->out_w || l->cin != p->cout) {
            return CFK_ERR_LAYOUT;
        }
    } else if (l->cin != 1u) {
        return CFK_ERR_LAYOUT; /* the input is a grayscale frame */
    }
    if (l->int32_out != (index + 1u == m->n_layers)) {
        return CFK_ERR_LAYOUT;
    }
    if (l->kind == CFK_LAYER_MAXPOOL) {
        return (l->cin == l->cout && l->pad == 0u && !l->int32_out) ? CFK_OK : CFK_ERR_LAYOUT;
    }
    if (l->kind != CFK_LAYER_CONV) {
        return CFK_ERR_LAYOUT;
    }
    if ((uint32_t)l->kernel * l->kernel * l->cin > CFK_MAX_REDUCTION || l->shift > CFK_MAX_SHIFT) {
        return CFK_ERR_LIMITS;
    }
    if (*channels + l->cout > (unsigned)CFK_MAX_TOTAL_CHANNELS) {
        return CFK_ERR_LIMITS;
    }
    n_weights = (uint32_t)l->cout * l->kernel * l->kernel * l->cin;
    w_at = rd32(e + 20);
    k_at = rd32(e + 24);
    lam_at = rd32(e + 28);
    if (!section_ok(w_at, n_weights, payload_size) || !section_ok(k_at, 4u * l->cout, payload_size)
        || !section_ok(lam_at, 8u * l->cout, payload_size)) {
        return CFK_ERR_LAYOUT;
    }
    /* int8_t is the signed type of the blob's uint8_t bytes: this access is well defined. */
    l->weights = (const int8_t *)(const void *)(payload + w_at);
    for (c = 0; c < l->cout; c++) {
        int64_t lam = rd64(payload + lam_at + 8u * c);
        if (lam > MAX_ABS_LAMBDA || lam < -MAX_ABS_LAMBDA) {
            return CFK_ERR_LIMITS;
        }
        m->k[*channels + c] = rd_i32(payload + k_at + 4u * c);
        m->lambda[*channels + c] = lam;
    }
    *channels += l->cout;
    return CFK_OK;
}

int cfk_model_load(cfk_model_t *m, const uint8_t *blob, size_t size)
{
    uint32_t payload_size;
    unsigned i, channels = 0;
    int status;
    const cfk_layer_t *last;
    if (m == 0 || blob == 0) {
        return CFK_ERR_ARG;
    }
    if (size < CFK_HEADER_SIZE) {
        return CFK_ERR_TRUNCATED;
    }
    if (blob[0] != 'C' || blob[1] != 'F' || blob[2] != 'K' || blob[3] != 'N') {
        return CFK_ERR_MAGIC;
    }
    if (rd16(blob + 4) != CFK_FORMAT_VERSION) {
        return CFK_ERR_VERSION;
    }
    payload_size = rd32(blob + 8);
    if (rd16(blob + 6) != CFK_HEADER_SIZE || size - CFK_HEADER_SIZE != payload_size) {
        return CFK_ERR_TRUNCATED;
    }
    m->crc32 = rd32(blob + 12);
    if (cfk_crc32(blob + 16, size - 16u) != m->crc32) {
        return CFK_ERR_CRC;
    }
    m->blob_size = (uint32_t)size;
    m->in_h = rd16(blob + 16);
    m->in_w = rd16(blob + 18);
    m->out_h = rd16(blob + 20);
    m->out_w = rd16(blob + 22);
    m->out_channels = rd16(blob + 24);
    m->n_layers = rd16(blob + 26);
    m->logit_frac_bits = blob[28];
    m->stride = blob[29];
    m->variant = blob[30];
    if (m->n_layers == 0u || m->n_layers > CFK_MAX_LAYERS) {
        return CFK_ERR_LIMITS;
    }
    if ((uint32_t)m->n_layers * LAYER_ENTRY_SIZE > payload_size) {
        return CFK_ERR_LAYOUT;
    }
    if (m->logit_frac_bits < 4u || m->logit_frac_bits > 24u) {
        return CFK_ERR_LIMITS;
    }
    for (i = 0; i < m->n_layers; i++) {
        status = load_layer(m, i, blob + CFK_HEADER_SIZE, payload_size, &channels);
        if (status != CFK_OK) {
            return status;
        }
    }
    last = &m->layers[m->n_layers - 1u];
    /* The decoder reads a position map and an LED map. */
    if (m->layers[0].in_h != m->in_h || m->layers[0].in_w != m->in_w || last->out_h != m->out_h
        || last->out_w != m->out_w || last->cout != m->out_channels || m->out_channels != 2u
        || m->stride == 0u || (uint32_t)m->out_h * m->stride != m->in_h
        || (uint32_t)m->out_w * m->stride != m->in_w) {
        return CFK_ERR_LAYOUT;
    }
    return CFK_OK;
}

/* ---- schedule (cfkit/deploy/memplan.py: schedule, ring_rows) ---- */

void cfk_cursor_init(cfk_cursor_t *cursor)
{
    unsigned i;
    for (i = 0; i < (unsigned)CFK_MAX_LAYERS; i++) {
        cursor->done[i] = -1;
    }
}

int cfk_cursor_next(const cfk_model_t *m, unsigned band_rows, cfk_cursor_t *cursor, cfk_step_t *step)
{
    unsigned i = m->n_layers - 1u;
    long first, last;
    if (cursor->done[i] >= (long)m->layers[i].out_h - 1) {
        return 0;
    }
    for (;;) {
        const cfk_layer_t *l = &m->layers[i];
        first = cursor->done[i] + 1L;
        last = first + (long)band_rows;
        if (last > (long)l->out_h) {
            last = (long)l->out_h;
        }
        last -= 1;
        if (i == 0u) {
            break;
        }
        {
            long need = (long)l->stride * last - (long)l->pad + (long)l->kernel - 1L;
            long below = (long)m->layers[i - 1u].out_h - 1L;
            if (need > below) {
                need = below;
            }
            if (cursor->done[i - 1u] >= need) {
                break;
            }
        }
        i--;
    }
    step->layer = (uint16_t)i;
    step->first = (uint16_t)first;
    step->count = (uint16_t)(last - first + 1L);
    cursor->done[i] = (int16_t)last;
    return 1;
}

static unsigned tallest_layer(const cfk_model_t *m)
{
    unsigned i, rows = 0;
    for (i = 0; i < m->n_layers; i++) {
        if (m->layers[i].out_h > rows) {
            rows = m->layers[i].out_h;
        }
    }
    return rows;
}

/* Ring capacities (rows), arena bytes and step count of a band height. */
static int plan_rings(const cfk_model_t *m, unsigned band_rows, uint16_t *rows, uint32_t *bytes, uint32_t *steps)
{
    cfk_cursor_t cursor;
    cfk_step_t step;
    uint32_t count = 0;
    unsigned i;
    if (band_rows < 1u || band_rows > tallest_layer(m)) {
        return CFK_ERR_ARG;
    }
    for (i = 0; i < (unsigned)CFK_MAX_LAYERS; i++) {
        rows[i] = 0;
    }
    cfk_cursor_init(&cursor);
    for (;;) {
        /* The oldest row the next layer still reads is set by its progress before this step. */
        const cfk_cursor_t before = cursor;
        if (!cfk_cursor_next(m, band_rows, &cursor, &step)) {
            break;
        }
        count++;
        if (step.layer + 1u < m->n_layers) {
            const cfk_layer_t *n = &m->layers[step.layer + 1u];
            long oldest = (long)n->stride * (before.done[step.layer + 1u] + 1L) - (long)n->pad;
            long span;
            if (oldest < 0) {
                oldest = 0;
            }
            if (oldest > (long)step.first) {
                oldest = (long)step.first;
            }
            span = (long)step.first + (long)step.count - oldest;
            if (span > (long)rows[step.layer]) {
                rows[step.layer] = (uint16_t)span;
            }
        }
    }
    *bytes = 0;
    for (i = 0; i + 1u < m->n_layers; i++) {
        const cfk_layer_t *l = &m->layers[i];
        *bytes += ((uint32_t)rows[i] * l->out_w * l->cout + 7u) & ~7u;
    }
    *steps = count;
    return CFK_OK;
}

int cfk_session_required_bytes(const cfk_model_t *model, unsigned band_rows, uint32_t *bytes)
{
    uint16_t rows[CFK_MAX_LAYERS];
    uint32_t steps;
    if (model == 0 || bytes == 0) {
        return CFK_ERR_ARG;
    }
    return plan_rings(model, band_rows, rows, bytes, &steps);
}

int cfk_session_init(cfk_session_t *s, const cfk_model_t *m, unsigned band_rows, uint8_t *arena,
                     size_t arena_size)
{
    uint32_t bytes, offset = 0;
    unsigned i;
    int status;
    if (s == 0 || m == 0 || arena == 0) {
        return CFK_ERR_ARG;
    }
    status = plan_rings(m, band_rows, s->ring_rows, &bytes, &s->steps);
    if (status != CFK_OK) {
        return status;
    }
    if (arena_size < bytes) {
        return CFK_ERR_ARENA;
    }
    for (i = 0; i < (unsigned)CFK_MAX_LAYERS; i++) {
        s->ring[i] = 0;
        if (i + 1u < m->n_layers) {
            const cfk_layer_t *l = &m->layers[i];
            s->ring[i] = arena + offset;
            offset += ((uint32_t)s->ring_rows[i] * l->out_w * l->cout + 7u) & ~7u;
        }
    }
    s->model = m;
    s->band_rows = (uint16_t)band_rows;
    s->arena_bytes = bytes;
    return CFK_OK;
}

void cfk_memory_report(const cfk_session_t *s, cfk_memory_t *r)
{
    const cfk_model_t *m = s->model;
    r->blob = m->blob_size;
    r->input = (uint32_t)m->in_h * m->in_w;
    r->arena = s->arena_bytes;
    r->output = 4u * m->out_channels * m->out_h * m->out_w;
    r->state = (uint32_t)(sizeof(cfk_model_t) + sizeof(cfk_session_t));
    r->total = r->blob + r->input + r->arena + r->output + r->state;
}

/* ---- layers ---- */

/* Row y of layer `index`'s input: the image for the first layer, else a slot of the previous ring. */
static const uint8_t *input_row(const cfk_session_t *s, unsigned index, const uint8_t *image, unsigned y)
{
    const cfk_layer_t *l = &s->model->layers[index];
    if (index == 0u) {
        return image + (uint32_t)y * l->in_w;
    }
    return s->ring[index - 1u] + (uint32_t)(y % s->ring_rows[index - 1u]) * l->in_w * l->cin;
}

static uint8_t requant_u8(int32_t acc, int32_t k, int64_t lambda, unsigned shift)
{
    int64_t v = (int64_t)k * acc + lambda;
    if (v < 0) {
        return 0u; /* floor(v / 2^d) < 0 clips to 0: no right shift of a negative value */
    }
    return cfk_clip_u8(v >> shift);
}

static int32_t requant_i32(int32_t acc, int32_t k, int64_t lambda, unsigned shift)
{
    int64_t v = (int64_t)k * acc + lambda;
    /* floor(v / 2^d) for negative v too; |v| < 2^62 by the loader's bounds, so -v cannot overflow. */
    int64_t q = v >= 0 ? (v >> shift) : -((-v - 1) >> shift) - 1;
    if (q > INT32_MAX) {
        return INT32_MAX;
    }
    return q < INT32_MIN ? INT32_MIN : (int32_t)q;
}

static void conv_pixels(const cfk_session_t *s, unsigned index, const uint8_t *image, int32_t *maps,
                        unsigned first_row, uint32_t p0, uint32_t p1)
{
    const cfk_model_t *m = s->model;
    const cfk_layer_t *l = &m->layers[index];
    const unsigned k = l->kernel, cin = l->cin;
    const uint32_t kernel_size = (uint32_t)k * k * cin;
    const uint32_t plane = (uint32_t)l->out_h * l->out_w;
    const int32_t *mult = &m->k[l->param_index];
    const int64_t *offs = &m->lambda[l->param_index];
    const uint8_t *rows[CFK_MAX_KERNEL]; /* input rows of the window (or NULL: zero padding) */
    uint32_t p;
    for (p = p0; p < p1; p++) {
        const unsigned r = first_row + (unsigned)(p / l->out_w);
        const unsigned c = (unsigned)(p % l->out_w);
        const long y0 = (long)r * l->stride - (long)l->pad;
        const long x0 = (long)c * l->stride - (long)l->pad;
        /* Columns of the window inside the image: x0 + kx_lo .. x0 + kx_hi - 1. Consecutive kx are contiguous
           both in the HWC input row and in the [ky][kx][cin] weights, so each window row is one dot product. */
        const unsigned kx_lo = x0 < 0 ? (unsigned)(-x0) : 0u;
        const unsigned kx_hi = x0 + (long)k > (long)l->in_w ? (unsigned)((long)l->in_w - x0) : k;
        const unsigned span = (kx_hi - kx_lo) * cin;
        unsigned ky, co;
        for (ky = 0; ky < k; ky++) {
            const long y = y0 + (long)ky;
            rows[ky] = (y < 0 || y >= (long)l->in_h) ? 0
                       : input_row(s, index, image, (unsigned)y) + (uint32_t)(x0 + (long)kx_lo) * cin;
        }
        for (co = 0; co < l->cout; co++) {
            const int8_t *w = l->weights + co * kernel_size + kx_lo * cin;
            int32_t acc = 0;
            for (ky = 0; ky < k; ky++) {
                if (rows[ky] != 0) { /* else: zero padding */
                    acc += cfk_dot_u8i8(rows[ky], w + (uint32_t)ky * k * cin, span);
                }
            }
            if (l->int32_out) {
                maps[co * plane + (uint32_t)r * l->out_w + c] = requant_i32(acc, mult[co], offs[co], l->shift);
            } else {
                uint8_t *out = s->ring[index] + (uint32_t)(r % s->ring_rows[index]) * l->out_w * l->cout;
                out[(uint32_t)c * l->cout + co] = requant_u8(acc, mult[co], offs[co], l->shift);
            }
        }
    }
}

static void maxpool_pixels(const cfk_session_t *s, unsigned index, const uint8_t *image, unsigned first_row,
                           uint32_t p0, uint32_t p1)
{
    const cfk_layer_t *l = &s->model->layers[index];
    uint32_t p;
    for (p = p0; p < p1; p++) {
        const unsigned r = first_row + (unsigned)(p / l->out_w);
        const unsigned c = (unsigned)(p % l->out_w);
        uint8_t *out = s->ring[index] + (uint32_t)(r % s->ring_rows[index]) * l->out_w * l->cout
                       + (uint32_t)c * l->cout;
        unsigned ky, kx, ch;
        for (ch = 0; ch < l->cout; ch++) {
            out[ch] = 0u;
        }
        /* Pooling windows lie inside the input (no padding, floor output size). */
        for (ky = 0; ky < l->kernel; ky++) {
            const uint8_t *row = input_row(s, index, image, r * l->stride + ky) + (uint32_t)c * l->stride * l->cin;
            for (kx = 0; kx < l->kernel; kx++) {
                for (ch = 0; ch < l->cout; ch++) {
                    const uint8_t v = row[kx * l->cin + ch];
                    if (v > out[ch]) {
                        out[ch] = v;
                    }
                }
            }
        }
    }
}

void cfk_step_run(const cfk_session_t *s, const cfk_step_t *step, const uint8_t *image, int32_t *maps,
                  unsigned core, unsigned cores)
{
    const cfk_layer_t *l = &s->model->layers[step->layer];
    const uint32_t pixels = (uint32_t)step->count * l->out_w;
    /* Core i takes output pixels [P i / n, P (i + 1) / n) of the step, row-major. */
    const uint32_t p0 = (uint32_t)(((uint64_t)pixels * core) / cores);
    const uint32_t p1 = (uint32_t)(((uint64_t)pixels * (core + 1u)) / cores);
    if (cores == 0u || core >= cores) {
        return;
    }
    if (l->kind == CFK_LAYER_MAXPOOL) {
        maxpool_pixels(s, step->layer, image, step->first, p0, p1);
    } else {
        conv_pixels(s, step->layer, image, maps, step->first, p0, p1);
    }
}

void cfk_infer_core(const cfk_session_t *s, const uint8_t *image, int32_t *maps, unsigned core, unsigned cores,
                    cfk_barrier_fn barrier, void *arg)
{
    cfk_cursor_t cursor;
    cfk_step_t step;
    cfk_cursor_init(&cursor);
    /* Every core walks the same schedule; the barrier keeps a step's inputs complete before it starts. */
    while (cfk_cursor_next(s->model, s->band_rows, &cursor, &step)) {
        cfk_step_run(s, &step, image, maps, core, cores);
        if (barrier != 0) {
            barrier(arg);
        }
    }
}

int cfk_infer(const cfk_session_t *s, const uint8_t *image, int32_t *maps)
{
    if (s == 0 || s->model == 0 || image == 0 || maps == 0) {
        return CFK_ERR_ARG;
    }
    cfk_infer_core(s, image, maps, 0u, 1u, 0, 0);
    return CFK_OK;
}

/* ---- decoding (cfkit/deploy/intmodel.py: sigmoid_q16, decode_integer) ---- */

uint16_t cfk_sigmoid_q16(int32_t logit, unsigned frac_bits)
{
    const unsigned shift = frac_bits - 4u; /* 16 table steps per logit unit */
    const int64_t limit = (int64_t)CFK_SIGMOID_RANGE << frac_bits;
    int64_t t = logit;
    uint32_t index, frac;
    int32_t low, high;
    if (t < -limit) {
        t = -limit;
    }
    if (t > limit) {
        t = limit;
    }
    t += limit;
    index = (uint32_t)(t >> shift);
    if (index > CFK_SIGMOID_TABLE_SIZE - 2u) {
        index = CFK_SIGMOID_TABLE_SIZE - 2u;
    }
    frac = (uint32_t)(t - ((int64_t)index << shift));
    low = cfk_sigmoid_lut[index];
    high = cfk_sigmoid_lut[index + 1u];
    /* The table increases, so the product is non-negative and the shift is a floor. */
    return (uint16_t)(low + (int32_t)(((uint32_t)(high - low) * frac) >> shift));
}

void cfk_decode(const cfk_model_t *m, const int32_t *maps, cfk_result_t *result)
{
    const uint32_t cells = (uint32_t)m->out_h * m->out_w;
    const int32_t *position = maps;
    const int32_t *led = maps + cells;
    const uint16_t centre_q4 = (uint16_t)((m->stride - 1u) * 16u / 2u);
    uint32_t i, best = 0, led_sum = 0;
    for (i = 1; i < cells; i++) {
        if (position[i] > position[best]) { /* strict: the first maximum wins, as numpy's argmax */
            best = i;
        }
    }
    for (i = 0; i < cells; i++) {
        led_sum += cfk_sigmoid_q16(led[i], m->logit_frac_bits);
    }
    result->u_q4 = (uint16_t)((best % m->out_w) * m->stride * 16u + centre_q4);
    result->v_q4 = (uint16_t)((best / m->out_w) * m->stride * 16u + centre_q4);
    result->led_q16 = (uint16_t)(led_sum / cells);
    result->confidence_q16 = cfk_sigmoid_q16(position[best], m->logit_frac_bits);
}
