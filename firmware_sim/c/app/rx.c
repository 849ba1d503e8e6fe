/* The receive path of rx.h: decode, authenticate, judge, count; the step clock; GND_CMD. */
#include "rx.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rx_internal.h"

const char *const rx_reason_names[RX_NREASONS] = {
    "foreign", "remote_or_error_frame", "extended_id", "unknown_id", "bad_dlc", "bad_crc",
    "out_of_range", "bad_mac", "implausible", "counter_repeat", "counter_jump"};

static const uint32_t OWN_IDS[] = {EDT_ID_EDT_SWITCH_CMD, EDT_ID_FSW_STATE_ANG,
                                   EDT_ID_FSW_STATE_RATE, EDT_ID_FSW_PARAMS,
                                   EDT_ID_FSW_HEALTH, EDT_ID_FSW_AUTH};

/* GND_CMD's table (protocols/ground_cmd.py PARAMETERS): range, integer */
static const struct { double lo, hi; int integer; } GROUND_TABLE[4] = {
    {-1.0, 1.0, 1}, {0.0, 2.0, 1}, {0.0, 13.1, 0}, {-100.0, 100.0, 0}};

void rx_reject(rx_t *rx, int reason, const char *name, const char *detail)
{
    rx->rejects[reason]++;
    snprintf(rx->last_reject, sizeof rx->last_reject, "rejected %s: %s (%s)", name,
             rx_reason_names[reason], detail);
}

unsigned long rx_rejected_total(const rx_t *rx)
{
    unsigned long n = 0;
    int i;
    for (i = 0; i < RX_NREASONS; i++)
        n += rx->rejects[i];
    return n;
}

void rx_init(rx_t *rx, const secoc_key_t *key, double period_ms)
{
    int i;
    memset(rx, 0, sizeof *rx);
    rx->key = key;
    rx->period_ms = period_ms;
    rx->drops_at = -1;
    rx->drops_now = -1;
    for (i = 0; i < EDT_NFRAMES; i++)
        rx_counter_reset(&rx->counters[i]);
}

/* ---- decode (protocols/codec.py Codec.decode) ---------------------------------------- */
/* -1 decoded into fr, else the reject reason */
static int decode(const bus_frame_t *in, rx_frame_t *fr)
{
    int rc, c;
    fr->f = 0;
    if (in->flags & (BUS_FLAG_ERR | BUS_FLAG_RTR))
        return RX_REMOTE_OR_ERROR;
    if (in->flags & BUS_FLAG_EXT)
        return RX_EXTENDED_ID;
    fr->f = edt_frame_by_id(in->id);
    if (fr->f == 0)
        return RX_UNKNOWN_ID;
    if ((in->flags & BUS_FLAG_FD) || in->dlc != 8 || in->len != 8)
        return RX_BAD_DLC;
    memcpy(fr->data, in->data, 8);
    rc = edt_decode(fr->f, fr->data, fr->v);
    if (rc == EDT_E_BAD_CRC)
        return RX_BAD_CRC;
    if (rc != EDT_OK)
        return RX_OUT_OF_RANGE;
    c = edt_signal_of_kind(fr->f, EDT_KIND_COUNTER);
    fr->counter = c >= 0 ? (unsigned)fr->v[c] : 0;
    return -1;
}

/* ---- the rolling counter (protocols/receiver.py _check_counter) ---------------------- */
int rx_settle(rx_t *rx, const rx_frame_t *fr)
{
    int idx = (int)(fr->f - edt_frames), c = edt_signal_of_kind(fr->f, EDT_KIND_COUNTER);
    unsigned delta = 0;
    char detail[64];
    counter_check_t out = rx_counter_check(&rx->counters[idx], fr->counter,
                                           c >= 0 ? fr->f->sig[c].bits : 4, &delta);
    if (out == COUNTER_REPEAT || out == COUNTER_JUMP) {
        snprintf(detail, sizeof detail, "counter %u, delta %u", fr->counter, delta);
        rx_reject(rx, out == COUNTER_REPEAT ? RX_COUNTER_REPEAT : RX_COUNTER_JUMP,
                  fr->f->name, detail);
        return 0;
    }
    rx->accepted[idx]++;
    return 1;
}

void rx_admit(rx_t *rx, const rx_frame_t *fr)
{
    rx->accepted[fr->f - edt_frames]++;
}

/* ---- the step clock (protocols/plausibility.py StepClock) ---------------------------- */
int64_t rx_clock_full_step(const rx_t *rx, double ms, double step_lo)
{
    double k = nearbyint(ms / rx->period_ms);   /* Python round(): half to even */
    if (!(k >= 0.0) || fabs(ms - nearbyint(k * rx->period_ms)) > 1.0 ||
        fmod(k, 65536.0) != step_lo)
        return -1;
    return (int64_t)k;
}

static int clock_judge(const rx_t *rx, int64_t k, int lossy)
{
    if (!rx->has_step)
        return 1;
    if (k == rx->step)
        return k == 0;
    return k - rx->step == 1 || (lossy && k - rx->step >= 1 && k - rx->step <= 7);
}

/* 1 plausible (*k set), 0 not (why in rx->last_reject via the caller) */
int rx_clock_check(rx_t *rx, double ms, double step_lo, int lossy, int64_t *k)
{
    *k = rx_clock_full_step(rx, ms, step_lo);
    if (*k < 0)
        return 0;
    if (clock_judge(rx, *k, lossy))
        return 1;
    if (rx->nchain > 0 && rx->nchain < 3 && *k == rx->chain[rx->nchain - 1] + 1)
        rx->chain[rx->nchain++] = *k;
    else {
        rx->chain[0] = *k;
        rx->nchain = 1;
    }
    return rx->nchain >= 3;      /* a consistent sequence of its own: re-anchor */
}

void rx_clock_commit(rx_t *rx, int64_t k)
{
    if (!clock_judge(rx, k, 1))
        rx->reanchors++;
    rx->has_step = 1;
    rx->step = k;
    rx->nchain = 0;
}

/* ---- GND_CMD (protocols/ground_cmd.py CommandWindow) --------------------------------- */
static int64_t ground_full_step(const rx_t *rx, double lo)
{
    int64_t d;
    if (!rx->has_step)
        return -1;
    d = (rx->step - (int64_t)lo) % 256;
    return rx->step - (d < 0 ? d + 256 : d);
}

static int ground_mac_ok(const rx_t *rx, const rx_frame_t *fr, int64_t fresh)
{
    const edt_frame_info_t *f = fr->f;
    int64_t raw[EDT_MAX_SIGNALS];
    uint8_t mask[8], data7[7];
    int j, m = edt_signal_of_kind(f, EDT_KIND_MAC);
    if (fresh < 0 || m < 0)
        return 0;
    /* the MAC field's bits: pack a frame whose only nonzero value is an all-ones MAC */
    memset(raw, 0, sizeof raw);
    raw[m] = (int64_t)((1ull << f->sig[m].bits) - 1u);
    if (f->pack(mask, raw) != 0)
        return 0;
    for (j = 0; j < 7; j++)
        data7[j] = (uint8_t)(fr->data[j] & ~mask[j]);
    return secoc_mac(rx->key, f->frame_id, data7, (uint64_t)fresh, f->sig[m].bits) ==
           (uint64_t)fr->v[m];
}

/* why a ground command is implausible now, or 0 */
static const char *ground_problem(const rx_t *rx, const rx_frame_t *fr, int64_t k)
{
    int i, p = (int)fr->v[EDT_SIG_GND_CMD_PARAM];
    double v = fr->v[EDT_SIG_GND_CMD_VALUE];
    if (!rx->has_step)
        return "a ground command before the first SIM_TIME";
    if (rx->step - k > RX_GROUND_AGE)
        return "a ground command older than 32 steps";
    for (i = 0; i < rx->ntaken && i < RX_GROUND_TAKEN; i++)
        if (rx->taken[i] == k)
            return "a second ground command for one step";
    if (p < 0 || p > 3)
        return "PARAM is not a parameter";
    if (!isfinite(v) || v < GROUND_TABLE[p].lo || v > GROUND_TABLE[p].hi)
        return "VALUE outside its parameter's range";
    if (GROUND_TABLE[p].integer && fabs(v - nearbyint(v)) > 1e-9)
        return "VALUE is not an integer";
    return 0;
}

static rx_event_kind_t ground(rx_t *rx, const rx_frame_t *fr, rx_event_t *ev)
{
    int64_t k = ground_full_step(rx, fr->v[EDT_SIG_GND_CMD_STEP]);
    const char *why;
    int p;
    if (!ground_mac_ok(rx, fr, k)) {
        rx_reject(rx, RX_BAD_MAC, "GND_CMD", "the MAC does not match its step");
        return RX_EV_NONE;
    }
    why = ground_problem(rx, fr, k);
    if (why != 0) {
        rx_reject(rx, RX_IMPLAUSIBLE, "GND_CMD", why);
        return RX_EV_NONE;
    }
    if (!rx_settle(rx, fr))
        return RX_EV_NONE;
    rx->taken[rx->ntaken++ % RX_GROUND_TAKEN] = k;
    if (rx->ntaken >= 2 * RX_GROUND_TAKEN)
        rx->ntaken -= RX_GROUND_TAKEN;
    p = (int)fr->v[EDT_SIG_GND_CMD_PARAM];
    ev->kind = RX_EV_GROUND;
    ev->param = p;
    ev->value = GROUND_TABLE[p].integer ? nearbyint(fr->v[EDT_SIG_GND_CMD_VALUE])
                                        : fr->v[EDT_SIG_GND_CMD_VALUE];
    return RX_EV_GROUND;
}

/* ---- one frame ----------------------------------------------------------------------- */
rx_event_kind_t rx_feed(rx_t *rx, const bus_frame_t *in, int64_t drops, rx_event_t *ev)
{
    rx_frame_t fr;
    unsigned i;
    int why;
    char detail[48];
    memset(ev, 0, sizeof *ev);
    rx->drops_now = drops;
    for (i = 0; i < sizeof OWN_IDS / sizeof OWN_IDS[0]; i++)
        if (in->id == OWN_IDS[i] && !(in->flags & BUS_FLAG_EXT)) {
            rx_reject(rx, RX_FOREIGN, edt_frame_by_id(in->id)->name,
                      "a frame under this node's own ID, sent by another");
            return RX_EV_NONE;
        }
    why = decode(in, &fr);
    if (why >= 0) {
        snprintf(detail, sizeof detail, "ID 0x%03X, DLC %u", (unsigned)in->id, in->dlc);
        rx_reject(rx, why, fr.f && why >= RX_BAD_DLC ? fr.f->name : "?", detail);
        return RX_EV_NONE;
    }
    if (fr.f->frame_id == EDT_ID_GND_CMD)
        return ground(rx, &fr, ev);
    if (fr.f->frame_id == EDT_ID_PLANT_AUTH)
        return rx_take_pdu(rx, &fr, ev);
    if (rx_slot_of(fr.f->frame_id) >= 0) {
        rx_hold(rx, &fr);
        return RX_EV_NONE;
    }
    rx_settle(rx, &fr);           /* no other frame of edt.dbc is for the flight software */
    return RX_EV_NONE;
}
