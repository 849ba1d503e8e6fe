/* The cycle and its frames (node.h). */
#define _POSIX_C_SOURCE 200809L
#include "node.h"

#include <math.h>
#include <string.h>
#include <time.h>

const char *const node_stage_names[NODE_NSTAGES] = {"compute", "send_cmd", "send", "total"};

/* FSW_AUTH LINK codes (VAL_ 520 LINK) */
enum { LINK_STATE_ANG = 0, LINK_STATE_RATE = 1, LINK_HEALTH = 2, LINK_PARAMS = 3 };

int64_t node_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

void node_init(node_t *n, const fsw_config_t *cfg, const secoc_key_t *key)
{
    memset(n, 0, sizeof *n);
    n->cfg = *cfg;
    n->key = key;
    n->ground_code = FSW_GROUND_NONE;
    fsw_init(&n->st, &n->cfg);
}

/* Encode frame `fi` from phys (payload signals set by the caller; COUNTER, MAC, CRC here)
 * into out; 0, or -1 (a value the codec refuses: NaN). step: the full step (the MAC's
 * freshness). */
static int encode(node_t *n, int fi, double *phys, int64_t step, uint8_t out[8])
{
    const edt_frame_info_t *f = &edt_frames[fi];
    int c = edt_signal_of_kind(f, EDT_KIND_COUNTER), m = edt_signal_of_kind(f, EDT_KIND_MAC);
    phys[c] = (double)n->tx_counter[fi];
    n->tx_counter[fi] = (n->tx_counter[fi] + 1u) % (1u << f->sig[c].bits);
    if (m >= 0)
        phys[m] = 0.0;
    if (edt_encode(f, phys, out) != EDT_OK)
        return -1;
    if (m >= 0) {                 /* the MAC over bytes 0..6 with its field 0, then the CRC */
        phys[m] = (double)secoc_mac(n->key, f->frame_id, out, (uint64_t)step, f->sig[m].bits);
        if (edt_encode(f, phys, out) != EDT_OK)
            return -1;
    }
    return 0;
}

/* Send the frames put since the last flush (udp_host: one datagram, docs/icd.md 2.2). */
static void flush_out(node_t *n, bus_t *bus)
{
    unsigned i, failed = bus_flush(bus);
    for (i = 0; i < n->nqueued; i++) {
        if (failed)
            n->send_errors++;
        else
            n->sent[n->queued[i]]++;
    }
    n->nqueued = 0;
}

static void put(node_t *n, bus_t *bus, int fi, const uint8_t data[8])
{
    bus_frame_t fr;
    memset(&fr, 0, sizeof fr);
    fr.id = edt_frames[fi].frame_id;
    fr.dlc = fr.len = 8;
    memcpy(fr.data, data, 8);
    if (bus->kind != BUS_UDP_HOST || !bus->batch) {   /* one frame per write, at once */
        if (bus_send(bus, &fr) == 0)
            n->sent[fi]++;
        else
            n->send_errors++;
        return;
    }
    if (n->nqueued == BUS_BATCH_MAX)
        flush_out(n, bus);
    bus_put(bus, &fr);                        /* queued (a classical 8-byte frame) */
    n->queued[n->nqueued++] = fi;
}

/* One frame of the cycle; link >= 0: followed by its FSW_AUTH with that LINK code. */
static void send(node_t *n, bus_t *bus, int fi, double *phys, int64_t step, int link)
{
    uint8_t data[8], pdu[8];
    double a[EDT_NSIG_FSW_AUTH];
    if (encode(n, fi, phys, step, data) != 0) {
        n->encode_errors++;
        return;
    }
    put(n, bus, fi, data);
    if (link < 0)
        return;
    memset(a, 0, sizeof a);
    a[EDT_SIG_FSW_AUTH_LINK] = link;
    a[EDT_SIG_FSW_AUTH_STEP] = (double)step;
    a[EDT_SIG_FSW_AUTH_AUTHENTICATOR] = (double)secoc_pdu_mac(
        n->key, edt_frames[fi].frame_id, data, 8, (uint64_t)step,
        edt_frames[EDT_FRAME_FSW_AUTH].sig[EDT_SIG_FSW_AUTH_AUTHENTICATOR].bits);
    if (encode(n, EDT_FRAME_FSW_AUTH, a, step, pdu) != 0) {
        n->encode_errors++;
        return;
    }
    put(n, bus, EDT_FRAME_FSW_AUTH, pdu);
}

static void send_estimate(node_t *n, bus_t *bus, const fsw_outputs_t *r, int64_t k)
{
    double ang[EDT_NSIG_FSW_STATE_ANG], rate[EDT_NSIG_FSW_STATE_RATE];
    memset(ang, 0, sizeof ang);
    memset(rate, 0, sizeof rate);
    ang[EDT_SIG_FSW_STATE_ANG_ALPHA] = fsw_wrap_pi(r->x_hat[0]);
    ang[EDT_SIG_FSW_STATE_ANG_BETA] = fsw_wrap_pi(r->x_hat[1]);
    ang[EDT_SIG_FSW_STATE_ANG_STEP] = (double)k;
    send(n, bus, EDT_FRAME_FSW_STATE_ANG, ang, k, LINK_STATE_ANG);
    rate[EDT_SIG_FSW_STATE_RATE_ALPHA_RATE] = r->x_hat[2];
    rate[EDT_SIG_FSW_STATE_RATE_BETA_RATE] = r->x_hat[3];
    rate[EDT_SIG_FSW_STATE_RATE_STEP] = (double)k;
    send(n, bus, EDT_FRAME_FSW_STATE_RATE, rate, k, LINK_STATE_RATE);
}

static void send_params_health(node_t *n, bus_t *bus, const fsw_outputs_t *r, int64_t k)
{
    double p[EDT_NSIG_FSW_PARAMS], h[EDT_NSIG_FSW_HEALTH];
    memset(p, 0, sizeof p);
    memset(h, 0, sizeof h);
    p[EDT_SIG_FSW_PARAMS_VT_TH] = n->cfg.v_tilde_threshold;
    p[EDT_SIG_FSW_PARAMS_P_TH] = n->cfg.power_threshold_w;
    p[EDT_SIG_FSW_PARAMS_MODE] = n->cfg.mode;
    p[EDT_SIG_FSW_PARAMS_GND_OVR] = n->ground_code;
    p[EDT_SIG_FSW_PARAMS_STEP] = (double)k;
    send(n, bus, EDT_FRAME_FSW_PARAMS, p, k, LINK_PARAMS);
    h[EDT_SIG_FSW_HEALTH_V_TILDE] = r->converged ? r->v_tilde : 0.0;
    h[EDT_SIG_FSW_HEALTH_NIS] = isfinite(r->nis) ? r->nis : 0.0;
    h[EDT_SIG_FSW_HEALTH_DIVERGED] = r->diverged != 0;
    h[EDT_SIG_FSW_HEALTH_RESETS] = r->resets < 7 ? (double)r->resets : 7.0;
    h[EDT_SIG_FSW_HEALTH_TAM_SC_MISSING] = r->tam_sc_missing != 0;
    h[EDT_SIG_FSW_HEALTH_TAM_TET_MISSING] = r->tam_tet_missing != 0;
    h[EDT_SIG_FSW_HEALTH_CONVERGED] = r->converged != 0;
    h[EDT_SIG_FSW_HEALTH_STEP] = (double)k;
    send(n, bus, EDT_FRAME_FSW_HEALTH, h, k, LINK_HEALTH);
}

static void inputs_of(const node_t *n, const rx_event_t *ev, fsw_inputs_t *in)
{
    memset(in, 0, sizeof *in);
    /* ms / 1000 is exact for whole seconds (ms * 1e-3 is not): as edt-fsw */
    in->t_s = ev->sim_time_ms / 1000.0;
    in->tam_sc_present = ev->have[RX_TAM_SC];
    memcpy(in->tam_sc_nt, ev->tam_sc_nt, sizeof in->tam_sc_nt);
    in->tam_sc_status = ev->have[RX_TAM_SC] ? ev->tam_sc_status : FSW_TAM_VALID;
    in->tam_tet_present = ev->have[RX_TAM_TETHER];
    memcpy(in->tam_tet_nt, ev->tam_tet_nt, sizeof in->tam_tet_nt);
    in->tam_tet_status = ev->have[RX_TAM_TETHER] ? ev->tam_tet_status : FSW_TAM_VALID;
    in->current_present = ev->have[RX_EDT_HK];
    in->current_ma = ev->have[RX_EDT_HK] ? ev->current_ma : NAN;
    in->ground_code = n->ground_code;
}

static void record(node_t *n, const int64_t t[4])
{
    unsigned long i = n->nlat++ % NODE_LAT_SAMPLES;
    int64_t d[NODE_NSTAGES];
    int s;
    d[NODE_COMPUTE] = t[1] - t[0];
    d[NODE_SEND_CMD] = t[2] - t[0];
    d[NODE_SEND] = t[3] - t[1];
    d[NODE_TOTAL] = t[3] - t[0];
    for (s = 0; s < NODE_NSTAGES; s++)
        n->lat_ns[s][i] = (uint32_t)(d[s] < 1 ? 1 : d[s] > 4000000000LL ? 4000000000LL : d[s]);
}

void node_step(node_t *n, bus_t *bus, const rx_event_t *ev, int64_t t_recv_ns)
{
    fsw_inputs_t in;
    double cmd[EDT_NSIG_EDT_SWITCH_CMD];
    int64_t t[4];
    t[0] = t_recv_ns;
    inputs_of(n, ev, &in);
    if (n->have_last && n->last_t_s == in.t_s && n->last_step == ev->step) {
        n->duplicates++;          /* the handshake's step 0 again: answer, do not re-cycle */
    } else {
        fsw_cycle(&n->st, &n->cfg, &in, &n->out);
        n->have_last = 1;
        n->last_t_s = in.t_s;
        n->last_step = ev->step;
    }
    t[1] = node_now_ns();
    memset(cmd, 0, sizeof cmd);
    cmd[EDT_SIG_EDT_SWITCH_CMD_SWITCH_CMD] = n->out.closed != 0;
    cmd[EDT_SIG_EDT_SWITCH_CMD_REASON] = n->out.reason;
    cmd[EDT_SIG_EDT_SWITCH_CMD_STEP] = (double)ev->step;
    send(n, bus, EDT_FRAME_EDT_SWITCH_CMD, cmd, ev->step, -1);
    flush_out(n, bus);            /* the command alone first: the plant waits for it */
    t[2] = node_now_ns();
    if (n->out.converged)
        send_estimate(n, bus, &n->out, ev->step);
    send_params_health(n, bus, &n->out, ev->step);   /* FSW_HEALTH stays the last frame */
    flush_out(n, bus);            /* the rest of the cycle in one datagram */
    t[3] = node_now_ns();
    n->cycles++;
    record(n, t);
}

void node_ground(node_t *n, const rx_event_t *ev)
{
    switch (ev->param) {
    case 0: n->ground_code = ev->value < 0 ? FSW_GROUND_NONE
                             : ev->value != 0 ? FSW_GROUND_CLOSED : FSW_GROUND_OPEN; break;
    case 1: n->cfg.mode = (int)ev->value; break;        /* 0 passive, 1 active, 2 open */
    case 2: n->cfg.v_tilde_threshold = ev->value; break;
    default: n->cfg.power_threshold_w = ev->value; break;
    }
    n->ground_applied[ev->param & 3]++;
}
