/* The holding pen of rx.h (protocols/secured.py HoldingPen, firmware_sim/rx_guard.py):
 * SIM_TIME and the measurements wait for the PLANT_AUTH that verifies them.
 *
 * - A PDU verifies the first held candidate of its link whose authenticator matches at the
 *   PDU's step (its 8-bit STEP resolved at or before a reference step); the candidates held
 *   before that one stay held until the verified one is accepted (a replayed old pair between
 *   a genuine frame and its PDU must not condemn it): a SIM_TIME's are then not followed by
 *   their PDU, bad_mac (or, after a receive-queue overflow, lost); a measurement's are judged
 *   with the rest of the step's, by their own PDU or as never verified;
 * - a PDU that verifies none of the held candidates of its link is bad_mac; one with none
 *   held is lost (its frame was lost on the way);
 * - a SIM_TIME PDU is resolved against the step the candidate claims; the verified SIM_TIME
 *   must then be the clock's next step and pass its counter: it starts the step, and the
 *   measurement PDUs received since the previous SIM_TIME are paired at that step. */
#include <string.h>

#include "rx_internal.h"

#define STEP_CIRCLE_HALF 32768

static const char *const SLOT_NAMES[RX_NSLOTS] = {"SIM_TIME", "TAM_SC", "TAM_TETHER",
                                                   "EDT_HK"};

int rx_slot_of(uint32_t frame_id)
{
    switch (frame_id) {
    case EDT_ID_SIM_TIME: return RX_SIM_TIME;
    case EDT_ID_TAM_SC: return RX_TAM_SC;
    case EDT_ID_TAM_TETHER: return RX_TAM_TETHER;
    case EDT_ID_EDT_HK: return RX_EDT_HK;
    default: return -1;
    }
}

/* frames were dropped by the kernel since the last step (before the first step: any known
 * drop count, since the node cannot tell yet) */
static int lossy(const rx_t *rx)
{
    return rx->drops_now >= 0 && rx->drops_now != rx->drops_at;
}

/* a candidate not followed by its PDU */
static void unverified(rx_t *rx, int slot)
{
    if (lossy(rx)) {               /* its PDU may be what the kernel dropped */
        rx->after_loss++;
        rx->lost_pdus++;
        return;
    }
    rx_reject(rx, RX_BAD_MAC, SLOT_NAMES[slot], "not followed by its PLANT_AUTH");
}

static void remove_first(rx_t *rx, int slot, int n)
{
    memmove(&rx->held[slot][0], &rx->held[slot][n],
            (size_t)(rx->nheld[slot] - n) * sizeof rx->held[slot][0]);
    rx->nheld[slot] -= n;
}

/* give up the first n candidates of a slot, unverified */
static void drop_first(rx_t *rx, int slot, int n)
{
    int i;
    for (i = 0; i < n; i++)
        unverified(rx, slot);
    remove_first(rx, slot, n);
}

void rx_hold(rx_t *rx, const rx_frame_t *fr)
{
    int slot = rx_slot_of(fr->f->frame_id);
    if (rx->nheld[slot] == RX_MAX_HELD)
        drop_first(rx, slot, 1);
    rx->held[slot][rx->nheld[slot]++] = *fr;
}

static int pdu_verifies(const rx_t *rx, const rx_frame_t *pdu, const rx_frame_t *fr,
                        int64_t step)
{
    const edt_signal_info_t *a = &pdu->f->sig[EDT_SIG_PLANT_AUTH_AUTHENTICATOR];
    uint64_t tag;
    if (step < 0 || (int64_t)pdu->v[EDT_SIG_PLANT_AUTH_STEP] != step % 256)
        return 0;
    tag = secoc_pdu_mac(rx->key, fr->f->frame_id, fr->data, 8, (uint64_t)step, a->bits);
    return tag == (uint64_t)pdu->v[EDT_SIG_PLANT_AUTH_AUTHENTICATOR];
}

/* the step a SIM_TIME candidate's PDU is resolved against (rx_guard._sim_time_reference) */
static int64_t sim_reference(const rx_t *rx, const rx_frame_t *sim)
{
    double lo = sim->v[EDT_SIG_SIM_TIME_STEP];
    int64_t own = rx_clock_full_step(rx, sim->v[EDT_SIG_SIM_TIME_SIM_TIME_MS], lo);
    if (own >= 0)
        return own;
    return secoc_full_step((uint64_t)lo, (rx->has_step ? rx->step : 0) + STEP_CIRCLE_HALF, 16);
}

/* remove the candidate at index i of a slot (those before and after it stay held) */
static void remove_at(rx_t *rx, int slot, int i)
{
    memmove(&rx->held[slot][i], &rx->held[slot][i + 1],
            (size_t)(rx->nheld[slot] - i - 1) * sizeof rx->held[slot][0]);
    rx->nheld[slot]--;
}

/* Pair a PDU with the held candidates of its slot; the verified one goes to *out (its step
 * to *step) and 1 comes back, else 0. reference < 0: the SIM_TIME rule. The candidates
 * before the verified one stay held, their number in *kept, for the caller to settle once it
 * has judged the verified one (secured.HoldingPen.settle_earlier). */
static int pair(rx_t *rx, const rx_frame_t *pdu, int slot, int64_t reference,
                rx_frame_t *out, int64_t *step, int *kept)
{
    uint64_t lo = (uint64_t)pdu->v[EDT_SIG_PLANT_AUTH_STEP];
    int i;
    for (i = 0; i < rx->nheld[slot]; i++) {
        const rx_frame_t *c = &rx->held[slot][i];
        int64_t ref = reference >= 0 ? reference : sim_reference(rx, c);
        int64_t s;
        if (ref < 0)
            continue;
        s = secoc_full_step(lo, ref, 8);
        if (pdu_verifies(rx, pdu, c, s)) {
            *out = *c;
            *step = s;
            *kept = i;
            remove_at(rx, slot, i);
            return 1;
        }
    }
    if (rx->nheld[slot] > 0 && !lossy(rx))
        rx_reject(rx, RX_BAD_MAC, "PLANT_AUTH", "verifies no held frame of its link");
    else
        rx->lost_pdus++;                       /* its frame was lost (or dropped) */
    return 0;
}

/* an authentic but implausible frame: it and its PDU are refused */
static void refuse_pair(rx_t *rx, const char *name, const char *why)
{
    rx_reject(rx, RX_IMPLAUSIBLE, name, why);
    rx_reject(rx, RX_IMPLAUSIBLE, "PLANT_AUTH", "the PDU of a refused frame");
}

static void fill_event(const rx_frame_t *fr, int slot, rx_event_t *ev)
{
    ev->have[slot] = 1;
    if (slot == RX_EDT_HK) {
        ev->current_ma = fr->v[EDT_SIG_EDT_HK_CURRENT];
        return;
    }
    /* TAM_SC and TAM_TETHER share a layout (BX, BY, BZ, STATUS) */
    memcpy(slot == RX_TAM_SC ? ev->tam_sc_nt : ev->tam_tet_nt, &fr->v[EDT_SIG_TAM_SC_BX],
           3 * sizeof(double));
    *(slot == RX_TAM_SC ? &ev->tam_sc_status : &ev->tam_tet_status) =
        (int)fr->v[EDT_SIG_TAM_SC_STATUS];
}

/* The measurement of step k among the verified candidates of one slot (rx_guard._choose). */
static void choose(rx_t *rx, int slot, const rx_held_t *ver, const int *vslot, int nver,
                   int64_t k, int was_lossy, rx_event_t *ev)
{
    int cur[RX_MAX_PDUS], ncur = 0, i, picked = 0;
    for (i = 0; i < nver; i++) {
        if (vslot[i] != slot)
            continue;
        if (ver[i].step == k) {
            rx->accepted[EDT_FRAME_PLANT_AUTH]++;
            cur[ncur++] = i;
        } else if (was_lossy) {       /* of a step whose SIM_TIME was lost here */
            rx->after_loss++;
            rx->accepted[EDT_FRAME_PLANT_AUTH]++;
            rx_settle(rx, &ver[i].frame);
        } else {
            refuse_pair(rx, SLOT_NAMES[slot], "a measurement of another step");
        }
    }
    if (ncur > 1)
        rx->contested++;
    for (i = ncur - 1; i >= 0; i--) {  /* a duplicate: the last that passes the counter */
        if (!picked && rx_settle(rx, &ver[cur[i]].frame)) {
            picked = 1;
            fill_event(&ver[cur[i]].frame, slot, ev);
        } else if (picked) {
            rx_reject(rx, RX_IMPLAUSIBLE, SLOT_NAMES[slot], "a second one in one step");
        }
    }
}

/* An accepted SIM_TIME: adopt its step, pair the step's measurement PDUs at it. */
static rx_event_kind_t adopt(rx_t *rx, const rx_frame_t *sim, rx_event_t *ev)
{
    rx_held_t ver[RX_MAX_PDUS];
    int vslot[RX_MAX_PDUS], nver = 0, i, slot, was_lossy, kept;
    int64_t k = rx_clock_full_step(rx, sim->v[EDT_SIG_SIM_TIME_SIM_TIME_MS],
                                   sim->v[EDT_SIG_SIM_TIME_STEP]);
    rx_clock_commit(rx, k);
    was_lossy = lossy(rx);
    for (i = 0; i < rx->npdus; i++) {
        slot = (int)rx->pdus[i].v[EDT_SIG_PLANT_AUTH_LINK];
        /* the ones held before a verified one stay held for their own PDU */
        if (pair(rx, &rx->pdus[i], slot, k, &ver[nver].frame, &ver[nver].step, &kept))
            vslot[nver++] = slot;
    }
    rx->npdus = 0;
    for (slot = RX_TAM_SC; slot < RX_NSLOTS; slot++)   /* the rest: never verified */
        drop_first(rx, slot, rx->nheld[slot]);
    rx->steps++;
    memset(ev, 0, sizeof *ev);
    for (slot = RX_TAM_SC; slot < RX_NSLOTS; slot++)
        choose(rx, slot, ver, vslot, nver, k, was_lossy, ev);
    rx->drops_at = rx->drops_now;
    ev->kind = RX_EV_STEP;
    ev->step = k;
    ev->sim_time_ms = sim->v[EDT_SIG_SIM_TIME_SIM_TIME_MS];
    return RX_EV_STEP;
}

rx_event_kind_t rx_take_pdu(rx_t *rx, const rx_frame_t *pdu, rx_event_t *ev)
{
    rx_frame_t sim;
    int64_t step, k;
    int ok, kept = 0;
    if ((int)pdu->v[EDT_SIG_PLANT_AUTH_LINK] != RX_SIM_TIME) {
        if (rx->npdus == RX_MAX_PDUS) {        /* a flood: the oldest is given up */
            memmove(&rx->pdus[0], &rx->pdus[1], (RX_MAX_PDUS - 1) * sizeof rx->pdus[0]);
            rx->npdus--;
            rx->lost_pdus++;
        }
        rx->pdus[rx->npdus++] = *pdu;
        return RX_EV_NONE;
    }
    /* the SIM_TIMEs held before the verified one are judged once it is admitted: a replayed
     * pair between a genuine SIM_TIME and its PLANT_AUTH must not condemn it */
    if (!pair(rx, pdu, RX_SIM_TIME, -1, &sim, &step, &kept))
        return RX_EV_NONE;
    ok = rx_clock_check(rx, sim.v[EDT_SIG_SIM_TIME_SIM_TIME_MS], sim.v[EDT_SIG_SIM_TIME_STEP],
                        lossy(rx), &k);
    if (!ok || k != step) {                    /* authentic but not the plant's next step */
        refuse_pair(rx, "SIM_TIME", ok ? "authenticated for another step"
                                       : "not the plant's next step");
        return RX_EV_NONE;
    }
    drop_first(rx, RX_SIM_TIME, kept);         /* not followed by their PDU: unverified */
    rx_admit(rx, pdu);
    if (!rx_settle(rx, &sim))
        return RX_EV_NONE;
    return adopt(rx, &sim, ev);
}
