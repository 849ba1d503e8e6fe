/* The bench's truncated HMACs and its key file (secoc.h; protocols/secoc.py). */
#include "secoc.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static const char LABEL[] = "EDT-SecOC-1";
static const char PDU_LABEL[] = "EDT-SecOC-PDU-1";

void secoc_key_init(secoc_key_t *k, const uint8_t *key, size_t key_len)
{
    hmac_sha256_key(&k->hmac, key, key_len);
}

static void put_le64(uint8_t *p, uint64_t v)
{
    unsigned i;
    for (i = 0; i < 8; i++)
        p[i] = (uint8_t)(v >> (8 * i));
}

/* The first `bits` bits of the tag read as a big-endian integer (bits <= 64). */
static uint64_t truncate_tag(const uint8_t tag[SHA256_DIGEST_BYTES], unsigned bits)
{
    uint64_t head = 0;
    unsigned i;
    for (i = 0; i < 8; i++)
        head = head << 8 | tag[i];
    return bits >= 64 ? head : head >> (64 - bits);
}

uint64_t secoc_mac(const secoc_key_t *k, uint32_t frame_id, const uint8_t data7[7],
                   uint64_t freshness, unsigned bits)
{
    uint8_t msg[sizeof LABEL - 1 + 2 + 7 + 8], tag[SHA256_DIGEST_BYTES];
    size_t n = sizeof LABEL - 1;
    memcpy(msg, LABEL, n);
    msg[n++] = (uint8_t)(frame_id & 0xFFu);
    msg[n++] = (uint8_t)(frame_id >> 8);
    memcpy(msg + n, data7, 7);
    n += 7;
    put_le64(msg + n, freshness);
    hmac_sha256_mac(&k->hmac, msg, sizeof msg, tag);
    return truncate_tag(tag, bits);
}

uint64_t secoc_pdu_mac(const secoc_key_t *k, uint32_t frame_id, const uint8_t *data,
                       unsigned dlc, uint64_t freshness, unsigned bits)
{
    uint8_t msg[sizeof PDU_LABEL - 1 + 3 + 64 + 8], tag[SHA256_DIGEST_BYTES];
    size_t n = sizeof PDU_LABEL - 1;
    if (dlc > 64)
        dlc = 64;
    memcpy(msg, PDU_LABEL, n);
    msg[n++] = (uint8_t)(frame_id & 0xFFu);
    msg[n++] = (uint8_t)(frame_id >> 8);
    msg[n++] = (uint8_t)dlc;
    memcpy(msg + n, data, dlc);
    n += dlc;
    put_le64(msg + n, freshness);
    n += 8;
    hmac_sha256_mac(&k->hmac, msg, n, tag);
    return truncate_tag(tag, bits);
}

int64_t secoc_full_step(uint64_t step_lo, int64_t reference, unsigned bits)
{
    /* reference - ((reference - step_lo) mod 2^bits), the modulo taken non-negative */
    int64_t modulus = (int64_t)1 << bits;
    int64_t d = (reference - (int64_t)step_lo) % modulus;
    if (d < 0)
        d += modulus;
    return reference - d;
}

static int hex_value(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

static int is_space(int c)
{
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

/* Python's bytes.fromhex(text.strip()): hex pairs, whitespace allowed between pairs. */
static int parse_key(const char *text, size_t len, uint8_t key[SECOC_KEY_BYTES])
{
    size_t i = 0, n = 0;
    while (i < len) {
        int hi, lo;
        if (is_space((unsigned char)text[i])) {
            i++;
            continue;
        }
        if (i + 1 >= len || n >= SECOC_KEY_BYTES)
            return -1;
        hi = hex_value((unsigned char)text[i]);
        lo = hex_value((unsigned char)text[i + 1]);
        if (hi < 0 || lo < 0)
            return -1;
        key[n++] = (uint8_t)(hi << 4 | lo);
        i += 2;
    }
    return n == SECOC_KEY_BYTES ? 0 : -1;
}

int secoc_load_key_file(const char *path, uint8_t key[SECOC_KEY_BYTES], char *err,
                        size_t err_len)
{
    char text[256];
    struct stat st;
    ssize_t got;
    int fd = open(path, O_RDONLY | O_NOCTTY);
    if (fd < 0 || fstat(fd, &st) != 0) {
        snprintf(err, err_len, "key file %s: %s; make one with 'python -m protocols.secoc "
                 "new-key %s' (edt-bench run makes its own)", path, strerror(errno), path);
        if (fd >= 0)
            close(fd);
        return -1;
    }
    if (!S_ISREG(st.st_mode)) {
        snprintf(err, err_len, "key file %s is not a regular file", path);
        close(fd);
        return -1;
    }
    if (st.st_mode & 077) {
        snprintf(err, err_len, "key file %s can be read by others (mode %04o); chmod 600 %s",
                 path, (unsigned)(st.st_mode & 07777), path);
        close(fd);
        return -1;
    }
    got = read(fd, text, sizeof text);
    close(fd);
    if (got < 0 || (size_t)got >= sizeof text || parse_key(text, (size_t)got, key) != 0) {
        snprintf(err, err_len, "key file %s must hold 64 hex digits (32 bytes)", path);
        return -1;
    }
    memset(text, 0, sizeof text);
    return 0;
}
