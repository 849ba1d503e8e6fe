/* Between rx.c (the receive path, the clock, GND_CMD) and rx_pen.c (the holding pen). */
#ifndef EDT_RX_INTERNAL_H
#define EDT_RX_INTERNAL_H

#include "rx.h"

void rx_reject(rx_t *rx, int reason, const char *name, const char *detail);
/* the counter check of a frame; 1 accepted (counted), 0 rejected (counted) */
int rx_settle(rx_t *rx, const rx_frame_t *fr);
/* count a frame accepted without a counter check (a verified PDU) */
void rx_admit(rx_t *rx, const rx_frame_t *fr);
int64_t rx_clock_full_step(const rx_t *rx, double ms, double step_lo);
int rx_clock_check(rx_t *rx, double ms, double step_lo, int lossy, int64_t *k);
void rx_clock_commit(rx_t *rx, int64_t k);
/* the slot (rx_slot) of a plant frame a PLANT_AUTH links, -1 for other frames */
int rx_slot_of(uint32_t frame_id);
void rx_hold(rx_t *rx, const rx_frame_t *fr);
rx_event_kind_t rx_take_pdu(rx_t *rx, const rx_frame_t *pdu, rx_event_t *ev);

#endif
