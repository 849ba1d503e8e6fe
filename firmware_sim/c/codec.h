/* The bench frames in C: cantools' generated pack/unpack (edt.h, made at build time from
 * protocols/edt.dbc) behind the rules of the bench's Python codec (protocols/codec.py).
 *
 * A frame's signals travel as an array of doubles in DBC order (EDT_SIG_<FRAME>_<SIGNAL>,
 * edt_signals.h): physical values in the DBC's units, enums as their integer value.
 *
 * Encode (protocols/codec.py Codec.encode with saturate=True): a value outside the DBC range is
 * clipped to it and converted to raw as round((value - offset) / scale), rounding half to even
 * (Python's round, which cantools' Python encoder uses); an enum must be one of its labels; a
 * STEP is taken modulo 2^bits; COUNTER and MAC are integers of their width; the CRC is
 * computed. cantools' generated _encode is not used: it truncates (cantools #635) and maps a
 * negative value of an unsigned signal to 0 (#679).
 *
 * Decode (Codec.decode): the CRC, then every payload signal (not COUNTER, CRC, MAC) inside its
 * DBC range widened by half an LSB and every enum one of its labels. */
#ifndef EDT_CODEC_H
#define EDT_CODEC_H

#include <stdint.h>

#include "edt_signals.h"

typedef enum {
    EDT_OK = 0,
    EDT_E_UNKNOWN_ID = -1,
    EDT_E_BAD_CRC = -2,
    EDT_E_OUT_OF_RANGE = -3, /* decode: a signal outside its range; encode: NaN, no label */
    EDT_E_INTERNAL = -4
} edt_status_t;

#define EDT_MAX_SIGNALS 12

const edt_frame_info_t *edt_frame_by_id(uint32_t frame_id);
/* The index of frame f's first signal of this kind (EDT_KIND_COUNTER, _MAC, ...), -1: none. */
int edt_signal_of_kind(const edt_frame_info_t *f, int kind);
/* phys (f->nsig values) -> out[8]; EDT_OK or EDT_E_OUT_OF_RANGE. */
int edt_encode(const edt_frame_info_t *f, const double *phys, uint8_t out[8]);
/* in[8] -> phys (f->nsig values); EDT_OK, EDT_E_BAD_CRC or EDT_E_OUT_OF_RANGE. */
int edt_decode(const edt_frame_info_t *f, const uint8_t in[8], double *phys);
/* The raw value of one physical value by the encode rules; EDT_OK or EDT_E_OUT_OF_RANGE. */
int edt_raw_of(const edt_signal_info_t *s, double value, int64_t *raw);

#endif
