/* The bench codec's rules around cantools' generated pack/unpack (codec.h). */
#include "codec.h"

#include <math.h>

#include "e2e.h"

const edt_frame_info_t *edt_frame_by_id(uint32_t frame_id)
{
    int i;
    for (i = 0; i < EDT_NFRAMES; i++)
        if (edt_frames[i].frame_id == frame_id)
            return &edt_frames[i];
    return 0;
}

int edt_signal_of_kind(const edt_frame_info_t *f, int kind)
{
    int j;
    for (j = 0; j < f->nsig; j++)
        if (f->sig[j].kind == kind)
            return j;
    return -1;
}

static int is_choice(const edt_signal_info_t *s, double value)
{
    int i;
    for (i = 0; i < s->nchoices; i++)
        if ((double)s->choices[i] == value)
            return 1;
    return 0;
}

/* An integer field (COUNTER, MAC): the value as it is, when it is an integer of the width. */
static int integer_field(const edt_signal_info_t *s, double value, int64_t *raw)
{
    double top = ldexp(1.0, s->bits);
    if (!(value >= 0.0 && value < top) || value != floor(value))
        return EDT_E_OUT_OF_RANGE;
    *raw = (int64_t)value;
    return EDT_OK;
}

int edt_raw_of(const edt_signal_info_t *s, double value, int64_t *raw)
{
    double top, wrapped, clipped;
    switch (s->kind) {
    case EDT_KIND_CRC:
        *raw = 0;
        return EDT_OK;
    case EDT_KIND_COUNTER:
    case EDT_KIND_MAC:
        return integer_field(s, value, raw);
    case EDT_KIND_STEP:           /* Python: int(value) % 2**bits */
        if (!isfinite(value))
            return EDT_E_OUT_OF_RANGE;
        top = ldexp(1.0, s->bits);
        wrapped = fmod(trunc(value), top);
        *raw = (int64_t)(wrapped < 0.0 ? wrapped + top : wrapped);
        return EDT_OK;
    default:
        break;
    }
    if (isnan(value))
        return EDT_E_OUT_OF_RANGE;
    clipped = value < s->minimum ? s->minimum : value > s->maximum ? s->maximum : value;
    if (s->nchoices > 0 && !is_choice(s, clipped))
        return EDT_E_OUT_OF_RANGE;
    /* Python's round(): half to even, which nearbyint gives in the default rounding mode */
    *raw = (int64_t)nearbyint((clipped - s->offset) / s->scale);
    return EDT_OK;
}

int edt_encode(const edt_frame_info_t *f, const double *phys, uint8_t out[8])
{
    int64_t raw[EDT_MAX_SIGNALS];
    int j, rc;
    if (f->nsig > EDT_MAX_SIGNALS)
        return EDT_E_INTERNAL;
    for (j = 0; j < f->nsig; j++) {
        rc = edt_raw_of(&f->sig[j], phys[j], &raw[j]);
        if (rc != EDT_OK)
            return rc;
    }
    if (f->pack(out, raw) != 0)
        return EDT_E_INTERNAL;
    out[7] = e2e_frame_crc(f->frame_id, out);
    return EDT_OK;
}

int edt_decode(const edt_frame_info_t *f, const uint8_t in[8], double *phys)
{
    int64_t raw[EDT_MAX_SIGNALS];
    int j;
    if (f->nsig > EDT_MAX_SIGNALS)
        return EDT_E_INTERNAL;
    if (e2e_frame_crc(f->frame_id, in) != in[7])
        return EDT_E_BAD_CRC;
    if (f->unpack(in, raw, phys) < 0)
        return EDT_E_INTERNAL;
    for (j = 0; j < f->nsig; j++) {
        const edt_signal_info_t *s = &f->sig[j];
        if (s->kind != EDT_KIND_VALUE && s->kind != EDT_KIND_STEP)
            continue;
        /* protocols/dbc.py SignalSpec.lo/.hi: the DBC range widened by half an LSB */
        if (phys[j] < s->minimum - 0.5 * s->scale || phys[j] > s->maximum + 0.5 * s->scale)
            return EDT_E_OUT_OF_RANGE;
        if (s->nchoices > 0 && !is_choice(s, phys[j]))
            return EDT_E_OUT_OF_RANGE;
    }
    return EDT_OK;
}
