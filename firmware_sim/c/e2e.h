/* End-to-end protection of the bench frames, as protocols/e2e.py defines it: CRC-8 SAE-J1850
 * (poly 0x1D, init 0xFF, xor-out 0xFF) over the 11-bit ID as two bytes (low, high) then data
 * bytes 0..6; rolling counters (4 bit, 8 bit for EDT_SWITCH_CMD). */
#ifndef EDT_E2E_H
#define EDT_E2E_H

#include <stddef.h>
#include <stdint.h>

uint8_t crc8_sae_j1850(const uint8_t *data, size_t len);
/* The E2E CRC of a frame: Data ID (ID low, ID high), then data[0..6]. */
uint8_t e2e_frame_crc(uint32_t can_id, const uint8_t data[8]);

typedef enum {
    COUNTER_FIRST, /* no previous counter: accept */
    COUNTER_OK,    /* delta 1: accept */
    COUNTER_GAP,   /* delta 2..max: accept, frames were lost */
    COUNTER_REPEAT,/* delta 0: reject */
    COUNTER_JUMP,  /* beyond max: reject (stale, or a gap too long to tell apart) */
    COUNTER_RESYNC /* a jump, then its successor: the sender restarted; accept */
} counter_check_t;

/* Receive-side state of one frame's counter (protocols/receiver.py's _CounterState). */
typedef struct {
    int last;      /* -1: none yet */
    int candidate; /* the counter of the last frame refused as a jump, -1: none */
} rx_counter_t;

void rx_counter_reset(rx_counter_t *c);
/* Judge and (when accepted) adopt a received counter; delta_out: (new - last) mod 2^bits.
 * A jump followed by its successor re-synchronises (COUNTER_RESYNC). */
counter_check_t rx_counter_check(rx_counter_t *c, unsigned value, unsigned bits,
                                 unsigned *delta_out);

#endif
