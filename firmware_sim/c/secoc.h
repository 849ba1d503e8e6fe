/* The bench's SecOC-style authentication (protocols/secoc.py, protocols/secured.py).
 *
 * MAC of an authenticated frame (EDT_SWITCH_CMD, GND_CMD):
 *   HMAC-SHA256(key, "EDT-SecOC-1" || ID (2 bytes LE) || data bytes 0..6 with the MAC field 0
 *               || freshness (the full step, 8 bytes LE)), its first `bits` bits (big-endian).
 * Authenticator of a cryptographic PDU (PLANT_AUTH, FSW_AUTH) for one secured frame:
 *   HMAC-SHA256(key, "EDT-SecOC-PDU-1" || ID (2 bytes LE) || DLC (1 byte) || the data bytes as
 *               sent || freshness (8 bytes LE)), its first `bits` bits.
 * The key file: 64 hex digits (32 bytes), a regular file that only its owner may read. */
#ifndef EDT_SECOC_H
#define EDT_SECOC_H

#include <stddef.h>
#include <stdint.h>

#include "sha256.h"

#define SECOC_KEY_BYTES 32u

typedef struct {
    hmac_sha256_key_t hmac;
} secoc_key_t;

/* Read and check a key file; 0, or -1 with the reason in err (a sentence without "error:"). */
int secoc_load_key_file(const char *path, uint8_t key[SECOC_KEY_BYTES], char *err,
                        size_t err_len);
void secoc_key_init(secoc_key_t *k, const uint8_t *key, size_t key_len);
uint64_t secoc_mac(const secoc_key_t *k, uint32_t frame_id, const uint8_t data7[7],
                   uint64_t freshness, unsigned bits);
uint64_t secoc_pdu_mac(const secoc_key_t *k, uint32_t frame_id, const uint8_t *data,
                       unsigned dlc, uint64_t freshness, unsigned bits);
/* The full step whose low `bits` bits are step_lo, nearest at or before reference. */
int64_t secoc_full_step(uint64_t step_lo, int64_t reference, unsigned bits);

#endif
