/* The cycle of the C flight software: an adopted step in, the cycle's frames out.
 *
 * Per adopted SIM_TIME of step k (docs/icd.md, firmware_sim/process.py FswNode._run_cycle):
 * one fsw_cycle on the measurements verified for k, then EDT_SWITCH_CMD (STEP = k, its MAC;
 * the mandatory answer, sent first), FSW_STATE_ANG and FSW_STATE_RATE only while CONVERGED,
 * FSW_PARAMS (the law parameters in force) and FSW_HEALTH last, each of those four followed
 * by its FSW_AUTH. The same SIM_TIME again (the plant's start-up handshake repeats step 0)
 * is answered again with the last cycle's outputs, without a second cycle.
 * A GND_CMD changes the law from the next cycle on. */
#ifndef EDT_NODE_H
#define EDT_NODE_H

#include <stdint.h>

#include "bus.h"
#include "fsw_core.h"
#include "rx.h"
#include "secoc.h"

#define NODE_LAT_SAMPLES 65536   /* per-cycle timings kept for the report (the last ones) */

enum node_stage { NODE_COMPUTE, NODE_SEND_CMD, NODE_SEND, NODE_TOTAL, NODE_NSTAGES };
extern const char *const node_stage_names[NODE_NSTAGES];

typedef struct {
    fsw_config_t cfg;
    fsw_state_t st;
    fsw_outputs_t out;            /* the last cycle's */
    int ground_code;              /* FSW_GROUND_NONE / _OPEN / _CLOSED */
    int have_last;
    double last_t_s;
    int64_t last_step;
    const secoc_key_t *key;
    unsigned tx_counter[EDT_NFRAMES];
    /* counts */
    unsigned long cycles, duplicates, send_errors, encode_errors, ground_applied[4];
    unsigned long sent[EDT_NFRAMES];
    int queued[BUS_BATCH_MAX];    /* udp_host: the frames put in the bus's batch, not sent */
    unsigned nqueued;
    /* timings [ns], a ring of the last NODE_LAT_SAMPLES cycles per stage */
    uint32_t lat_ns[NODE_NSTAGES][NODE_LAT_SAMPLES];
    unsigned long nlat;
} node_t;

/* cfg must have passed fsw_config_check */
void node_init(node_t *n, const fsw_config_t *cfg, const secoc_key_t *key);
/* One adopted step (ev->kind RX_EV_STEP); t_recv_ns: when its SIM_TIME arrived
 * (CLOCK_MONOTONIC). */
void node_step(node_t *n, bus_t *bus, const rx_event_t *ev, int64_t t_recv_ns);
/* One accepted GND_CMD (ev->kind RX_EV_GROUND). */
void node_ground(node_t *n, const rx_event_t *ev);
int64_t node_now_ns(void);

#endif
