/* SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104), as flight code carries them: no heap, no
 * library, constant-size context. Used for the bench's SecOC MACs (secoc.h). */
#ifndef EDT_SHA256_H
#define EDT_SHA256_H

#include <stddef.h>
#include <stdint.h>

#define SHA256_BLOCK_BYTES 64u
#define SHA256_DIGEST_BYTES 32u

typedef struct {
    uint32_t h[8];                    /* chaining value (FIPS 180-4 5.3.3) */
    uint64_t length_bytes;            /* message bytes so far */
    uint8_t block[SHA256_BLOCK_BYTES];
    size_t used;                      /* bytes in block */
} sha256_ctx_t;

void sha256_init(sha256_ctx_t *ctx);
void sha256_update(sha256_ctx_t *ctx, const uint8_t *data, size_t len);
void sha256_final(sha256_ctx_t *ctx, uint8_t digest[SHA256_DIGEST_BYTES]);
void sha256(const uint8_t *data, size_t len, uint8_t digest[SHA256_DIGEST_BYTES]);

/* HMAC with the key's pads precomputed once (a run's key does not change): the inner and
 * outer contexts after their 64-byte pad block. */
typedef struct {
    sha256_ctx_t inner;
    sha256_ctx_t outer;
} hmac_sha256_key_t;

void hmac_sha256_key(hmac_sha256_key_t *k, const uint8_t *key, size_t key_len);
void hmac_sha256_mac(const hmac_sha256_key_t *k, const uint8_t *msg, size_t len,
                     uint8_t tag[SHA256_DIGEST_BYTES]);
void hmac_sha256(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t len,
                 uint8_t tag[SHA256_DIGEST_BYTES]);
/* 1 when the n bytes of a and b are equal, in time independent of where they differ. */
int ct_equal(const uint8_t *a, const uint8_t *b, size_t n);

#endif
