/* The receive rules of the C flight software: only authenticated, plausible frames move its
 * state. The same rules as edt-fsw's (protocols/receiver.py, protocols/secured.py,
 * protocols/plausibility.py, protocols/ground_cmd.py, firmware_sim/rx_guard.py), written
 * again from docs/protocol.md and docs/icd.md:
 *
 *  1. foreign: a standard frame under an ID this flight software sends;
 *  2. decode: data frames only, 11-bit IDs of edt.dbc, DLC 8, the E2E CRC, every signal in
 *     its DBC range;
 *  3. bad_mac: GND_CMD's own MAC at its full step (resolved against the adopted step);
 *  4. implausible: GND_CMD outside its window (older than 32 steps, a second one for a step,
 *     a value outside its table);
 *  5. the rolling counter (repeat / jump rejected, gaps accepted, one resync after a jump).
 *
 * SIM_TIME, TAM_SC, TAM_TETHER and EDT_HK are candidates, held until a PLANT_AUTH verifies
 * them; an authenticated SIM_TIME that is the plant's next step starts a cycle with the
 * measurements of that step its PDUs verified. Fixed-size tables, no heap. */
#ifndef EDT_RX_H
#define EDT_RX_H

#include <stdint.h>

#include "bus.h"
#include "codec.h"
#include "e2e.h"
#include "secoc.h"

#define RX_MAX_HELD 32     /* candidates held per frame at most (protocols/secured.py) */
#define RX_MAX_PDUS 64     /* measurement PDUs held per step at most */
#define RX_GROUND_AGE 32   /* protocols/ground_cmd.py MAX_AGE_STEPS */
#define RX_GROUND_TAKEN 64 /* ground-command steps remembered (2 x the age window) */

/* why a frame was not used: protocols/codec.py REJECT_REASONS, in its order */
enum rx_reason {
    RX_FOREIGN, RX_REMOTE_OR_ERROR, RX_EXTENDED_ID, RX_UNKNOWN_ID, RX_BAD_DLC, RX_BAD_CRC,
    RX_OUT_OF_RANGE, RX_BAD_MAC, RX_IMPLAUSIBLE, RX_COUNTER_REPEAT, RX_COUNTER_JUMP,
    RX_NREASONS
};
extern const char *const rx_reason_names[RX_NREASONS];

/* the four plant frames a PLANT_AUTH may link (its LINK codes, VAL_ 280 LINK) */
enum rx_slot { RX_SIM_TIME = 0, RX_TAM_SC = 1, RX_TAM_TETHER = 2, RX_EDT_HK = 3, RX_NSLOTS };

typedef struct {
    const edt_frame_info_t *f;
    uint8_t data[8];
    double v[EDT_MAX_SIGNALS];   /* decoded signals, DBC order */
    unsigned counter;
} rx_frame_t;

typedef struct {
    rx_frame_t frame;
    int64_t step;                /* PDU: the step it verified; held: unused */
} rx_held_t;

/* What one received frame did. */
typedef enum { RX_EV_NONE = 0, RX_EV_STEP = 1, RX_EV_GROUND = 2 } rx_event_kind_t;

typedef struct {
    rx_event_kind_t kind;
    /* RX_EV_STEP: an adopted SIM_TIME and the measurements verified for its step */
    int64_t step;                /* full step k */
    double sim_time_ms;
    int have[RX_NSLOTS];         /* TAM_SC, TAM_TETHER, EDT_HK present (index by rx_slot) */
    double tam_sc_nt[3], tam_tet_nt[3], current_ma;
    int tam_sc_status, tam_tet_status;
    /* RX_EV_GROUND: an accepted GND_CMD */
    int param;                   /* 0 GND_OVR, 1 MODE, 2 VT_TH, 3 P_TH */
    double value;                /* integers snapped (GND_OVR, MODE) */
} rx_event_t;

typedef struct {
    const secoc_key_t *key;
    double period_ms;
    rx_counter_t counters[EDT_NFRAMES];
    /* the step clock (protocols/plausibility.py StepClock) */
    int has_step;
    int64_t step;
    int64_t chain[3];
    int nchain;
    /* the holding pen */
    rx_frame_t held[RX_NSLOTS][RX_MAX_HELD];
    int nheld[RX_NSLOTS];
    rx_frame_t pdus[RX_MAX_PDUS];   /* measurement PDUs since the last SIM_TIME */
    int npdus;
    int64_t drops_at;               /* receive-queue drops at the last step; -1: none yet */
    int64_t drops_now;
    /* GND_CMD steps accepted (ring) */
    int64_t taken[RX_GROUND_TAKEN];
    int ntaken;
    /* counts */
    unsigned long rejects[RX_NREASONS];
    unsigned long accepted[EDT_NFRAMES];
    unsigned long lost_pdus, after_loss, reanchors, contested, steps;
    char last_reject[160];
} rx_t;

void rx_init(rx_t *rx, const secoc_key_t *key, double period_ms);
/* Judge one received frame; drops: the bus's cumulative receive-queue drop count (-1:
 * unknown). Returns ev->kind. */
rx_event_kind_t rx_feed(rx_t *rx, const bus_frame_t *in, int64_t drops, rx_event_t *ev);
unsigned long rx_rejected_total(const rx_t *rx);

#endif
