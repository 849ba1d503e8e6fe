/* The types of the generated signal table (edt_signals.h, made by gen_signals.py). */
#ifndef EDT_SIGNAL_TYPES_H
#define EDT_SIGNAL_TYPES_H

#include <stdint.h>

typedef enum {
    EDT_KIND_VALUE,   /* a physical value: clipped to the DBC range, rounded half to even */
    EDT_KIND_STEP,    /* low bits of a step number: taken modulo 2^bits */
    EDT_KIND_COUNTER, /* the E2E rolling counter (an integer 0..2^bits-1) */
    EDT_KIND_MAC,     /* the SecOC MAC of an authenticated frame (an integer) */
    EDT_KIND_CRC      /* the E2E CRC (byte 7), computed by the codec */
} edt_signal_kind_t;

typedef struct {
    const char *name;
    uint8_t bits;
    uint8_t is_signed;
    uint8_t kind;          /* edt_signal_kind_t */
    double scale;          /* physical = raw * scale + offset */
    double offset;
    double minimum;        /* the DBC range, physical units */
    double maximum;
    const int *choices;    /* enum values (sorted), or 0 */
    int nchoices;
} edt_signal_info_t;

typedef struct {
    const char *name;
    uint32_t frame_id;
    uint8_t nsig;
    const edt_signal_info_t *sig;
    /* raw values (DBC order) -> 8 bytes, through cantools' generated _pack */
    int (*pack)(uint8_t *out, const int64_t *raw);
    /* physical values -> 8 bytes through cantools' own _encode (cross-check test only) */
    int (*pack_cantools)(uint8_t *out, const double *phys);
    /* 8 bytes -> raw and physical values (cantools' _unpack and _decode); returns 1 when every
     * signal passes cantools' _is_in_range, 0 when one does not, -1 on error */
    int (*unpack)(const uint8_t *in, int64_t *raw, double *phys);
} edt_frame_info_t;

#endif
