/* edt-fsw-c: the C flight software as a program (firmware_sim/c/README.md).
 *
 * The I/O shell around the flight algorithms of fsw_core.h: the bus (bus.h), the receive
 * rules (rx.h), the cycle and its frames (node.h), the command line (cli.h) and the report
 * (report.h). Everything is allocated statically before the loop; the cycle allocates
 * nothing. SIGINT/SIGTERM stop after the current frame, SIGUSR1 writes the report now. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "bus.h"
#include "cli.h"
#include "node.h"
#include "report.h"
#include "rx.h"
#include "secoc.h"

#define VERSION "edt-fsw-c 1 (protocols/edt.dbc \"micro-edoard-bench 1\")"
#define RECV_SLICE_MS 50          /* how often the loop looks at its flags on a quiet bus */
#define BUS_ERROR_PAUSE_NS 10000000L

static volatile sig_atomic_t stop_signal, report_now;
static cli_t cli;
static bus_t bus;
static rx_t rx;
static node_t node;
static secoc_key_t key;

static void on_stop(int sig) { stop_signal = sig; }
static void on_report(int sig) { (void)sig; report_now = 1; }

static void install_signals(void)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sigemptyset(&sa.sa_mask);
    sa.sa_handler = on_stop;          /* no SA_RESTART: poll returns at once */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sa.sa_handler = on_report;
    sigaction(SIGUSR1, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
}

static int load_key(void)
{
    uint8_t raw[SECOC_KEY_BYTES];
    char err[512];
    if (cli.key_file == NULL) {
        fprintf(stderr, "error: edt-fsw-c needs the run's key: the bench frames are "
                "authenticated; pass --key-file FILE (edt-bench run makes one per run and "
                "passes it as {key_file} / EDT_KEY_FILE; by hand: python -m protocols.secoc "
                "new-key FILE)\n");
        return EXIT_USAGE;
    }
    if (secoc_load_key_file(cli.key_file, raw, err, sizeof err) != 0) {
        fprintf(stderr, "error: %s\n", err);
        return EXIT_USAGE;
    }
    secoc_key_init(&key, raw, sizeof raw);
    memset(raw, 0, sizeof raw);
    return 0;
}

static void pause_after_error(void)
{
    struct timespec ts = {0, BUS_ERROR_PAUSE_NS};
    nanosleep(&ts, NULL);
}

/* the receive loop; returns the exit code */
static int serve(void)
{
    long errors = 0;
    int64_t last_frame = node_now_ns();
    bus_frame_t f;
    rx_event_t ev;
    while (!stop_signal) {
        int got;
        int64_t t_recv;
        if (report_now) {
            report_now = 0;
            report_write(cli.stats_file, &node, &rx, &bus, 0);
            report_line(&node, &rx);
        }
        got = bus_recv(&bus, &f, RECV_SLICE_MS);
        if (got < 0) {
            if (++errors >= cli.max_bus_errors) {
                fprintf(stderr, "error: the CAN bus failed %ld times in a row (%s); giving up\n",
                        errors, strerror(errno));
                return EXIT_BUS_DIED;
            }
            pause_after_error();
            continue;
        }
        errors = 0;
        t_recv = node_now_ns();
        if (got == 0) {
            if (cli.exit_after_idle_s > 0 && (t_recv - last_frame) > cli.exit_after_idle_s * 1e9) {
                fprintf(stderr, "edt-fsw-c: no frame for %g s, exiting\n", cli.exit_after_idle_s);
                return EXIT_CLEAN;
            }
            continue;
        }
        last_frame = t_recv;
        switch (rx_feed(&rx, &f, (int64_t)bus.drops, &ev)) {
        case RX_EV_STEP:
            node_step(&node, &bus, &ev, t_recv);
            if (cli.max_cycles > 0 && (long)node.cycles >= cli.max_cycles)
                return EXIT_CLEAN;
            break;
        case RX_EV_GROUND:
            node_ground(&node, &ev);
            break;
        default:
            break;
        }
    }
    return EXIT_CLEAN;
}

int main(int argc, char **argv)
{
    static const char *const modes[] = {"passive", "active", "open"};
    char err[512];
    int rc = cli_parse(&cli, argc, argv);
    if (rc != 0)
        return rc;
    if (cli.help) {
        cli_usage(stdout);
        return EXIT_CLEAN;
    }
    if (cli.version) {
        puts(VERSION);
        return EXIT_CLEAN;
    }
    if (load_key() != 0 || report_check(cli.stats_file) != 0)
        return EXIT_USAGE;
    if (bus_open(&bus, cli.interface, cli.channel, cli.port, err, sizeof err) != 0) {
        fprintf(stderr, "error: cannot open the CAN bus: %s\n", err);
        return EXIT_USAGE;
    }
    bus.batch = cli.batch > 0 && bus.kind == BUS_UDP_HOST;   /* docs/icd.md 2.2 */
    rx_init(&rx, &key, cli.sim_period_s * 1000.0);
    node_init(&node, &cli.cfg, &key);
    install_signals();
    fprintf(stderr, "edt-fsw-c: %s (%s); config %s; mode %s, Vtilde_th %g, P_th %g W, "
            "step %g s, estimator %s, pid %ld\n", bus.describe, cli.source,
            cli.config_file ? cli.config_file : "defaults", modes[cli.cfg.mode % 3],
            cli.cfg.v_tilde_threshold, cli.cfg.power_threshold_w, cli.cfg.step_s,
            cli.cfg.estimator == FSW_ESTIMATOR_ROBUST ? "robust" : "paper", (long)getpid());
    rc = serve();
    if (stop_signal)
        fprintf(stderr, "edt-fsw-c: stopping (signal %d)\n", (int)stop_signal);
    report_write(cli.stats_file, &node, &rx, &bus, 1);
    report_line(&node, &rx);
    bus_close(&bus);
    return rc;
}
