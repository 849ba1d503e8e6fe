/* Flat entry points into the C flight software's codec, E2E and SecOC for the Python tests
 * (hil_tests/test_fsw_c_codec.py, through ctypes): built as .build/libedt-fsw-c-test.so. */
#include <stdint.h>

#include "codec.h"
#include "e2e.h"
#include "secoc.h"
#include "sha256.h"

int h_nsig(uint32_t frame_id)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    return f ? f->nsig : -1;
}

const char *h_signal_name(uint32_t frame_id, int j)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    return f && j >= 0 && j < f->nsig ? f->sig[j].name : 0;
}

int h_encode(uint32_t frame_id, const double *phys, uint8_t *out)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    return f ? edt_encode(f, phys, out) : EDT_E_UNKNOWN_ID;
}

/* cantools' own _encode path (no clipping, no rounding of ours), then our CRC */
int h_encode_cantools(uint32_t frame_id, const double *phys, uint8_t *out)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    if (!f || f->pack_cantools(out, phys) != 0)
        return EDT_E_UNKNOWN_ID;
    out[7] = e2e_frame_crc(frame_id, out);
    return EDT_OK;
}

int h_decode(uint32_t frame_id, const uint8_t *in, double *phys)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    return f ? edt_decode(f, in, phys) : EDT_E_UNKNOWN_ID;
}

/* n frames of one ID at once (the cross-check's bulk path): rc[i] per frame */
void h_encode_many(uint32_t frame_id, int n, const double *phys, uint8_t *out, int *rc)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    int i;
    for (i = 0; i < n; i++)
        rc[i] = f ? edt_encode(f, phys + (long)i * f->nsig, out + 8L * i) : EDT_E_UNKNOWN_ID;
}

void h_decode_many(uint32_t frame_id, int n, const uint8_t *in, double *phys, int *rc)
{
    const edt_frame_info_t *f = edt_frame_by_id(frame_id);
    int i;
    for (i = 0; i < n; i++)
        rc[i] = f ? edt_decode(f, in + 8L * i, phys + (long)i * f->nsig) : EDT_E_UNKNOWN_ID;
}

uint8_t h_frame_crc(uint32_t frame_id, const uint8_t *data) { return e2e_frame_crc(frame_id, data); }

uint8_t h_crc8(const uint8_t *data, int len) { return crc8_sae_j1850(data, (size_t)len); }

void h_sha256(const uint8_t *msg, int len, uint8_t *digest) { sha256(msg, (size_t)len, digest); }

void h_hmac(const uint8_t *key, int key_len, const uint8_t *msg, int len, uint8_t *tag)
{
    hmac_sha256(key, (size_t)key_len, msg, (size_t)len, tag);
}

uint64_t h_mac(const uint8_t *key, uint32_t frame_id, const uint8_t *data7, uint64_t fresh,
               unsigned bits)
{
    secoc_key_t k;
    secoc_key_init(&k, key, SECOC_KEY_BYTES);
    return secoc_mac(&k, frame_id, data7, fresh, bits);
}

uint64_t h_pdu_mac(const uint8_t *key, uint32_t frame_id, const uint8_t *data, unsigned dlc,
                   uint64_t fresh, unsigned bits)
{
    secoc_key_t k;
    secoc_key_init(&k, key, SECOC_KEY_BYTES);
    return secoc_pdu_mac(&k, frame_id, data, dlc, fresh, bits);
}

int h_load_key(const char *path, uint8_t *key, char *err, int err_len)
{
    return secoc_load_key_file(path, key, err, (size_t)err_len);
}

int64_t h_full_step(uint64_t lo, int64_t ref, unsigned bits) { return secoc_full_step(lo, ref, bits); }

/* counter check sequence: values[i] -> out[i] (counter_check_t) on one fresh state */
void h_counter_seq(const unsigned *values, int n, unsigned bits, int *out)
{
    rx_counter_t c;
    int i;
    rx_counter_reset(&c);
    for (i = 0; i < n; i++)
        out[i] = (int)rx_counter_check(&c, values[i], bits, 0);
}
