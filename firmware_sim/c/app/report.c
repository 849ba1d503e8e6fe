/* The report of report.h. Its latency stages are edt-fsw's (firmware_sim/latency.py):
 * compute (SIM_TIME received -> cycle computed), send_cmd (-> EDT_SWITCH_CMD handed to the
 * bus), send (computed -> the last frame handed to the bus), total. */
#define _POSIX_C_SOURCE 200809L
#include "report.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint32_t sorted[NODE_LAT_SAMPLES];

static int cmp_u32(const void *a, const void *b)
{
    uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
    return x < y ? -1 : x > y;
}

/* min, p50, p99, max of one stage [us]; the count of samples */
static unsigned long stage(const node_t *n, int s, double q[4])
{
    unsigned long count = n->nlat < NODE_LAT_SAMPLES ? n->nlat : NODE_LAT_SAMPLES;
    if (count == 0)
        return 0;
    memcpy(sorted, n->lat_ns[s], count * sizeof sorted[0]);
    qsort(sorted, count, sizeof sorted[0], cmp_u32);
    q[0] = sorted[0] / 1e3;
    q[1] = sorted[(count - 1) / 2] / 1e3;
    q[2] = sorted[(unsigned long)((count - 1) * 0.99)] / 1e3;
    q[3] = sorted[count - 1] / 1e3;
    return count;
}

static void latency(FILE *f, const node_t *n)
{
    int s;
    fprintf(f, " \"latency\": {");
    for (s = 0; s < NODE_NSTAGES; s++) {
        double q[4];
        unsigned long c = stage(n, s, q);
        fprintf(f, "%s\n  \"%s\": {\"count\": %lu", s ? "," : "", node_stage_names[s], c);
        if (c)
            fprintf(f, ", \"min_us\": %.3f, \"p50_us\": %.3f, \"p99_us\": %.3f, "
                    "\"max_us\": %.3f}", q[0], q[1], q[2], q[3]);
        else
            fprintf(f, ", \"min_us\": null, \"p50_us\": null, \"p99_us\": null, "
                    "\"max_us\": null}");
    }
    fprintf(f, "},\n");
}

static void per_frame(FILE *f, const char *key, const unsigned long *v)
{
    int i, first = 1;
    fprintf(f, "\"%s\": {", key);
    for (i = 0; i < EDT_NFRAMES; i++)
        if (v[i]) {
            fprintf(f, "%s\"%s\": %lu", first ? "" : ", ", edt_frames[i].name, v[i]);
            first = 0;
        }
    fprintf(f, "}");
}

static void receiver(FILE *f, const rx_t *rx)
{
    int r;
    fprintf(f, " \"receiver\": {");
    per_frame(f, "accepted", rx->accepted);
    fprintf(f, ", \"rejects\": {");
    for (r = 0; r < RX_NREASONS; r++)
        fprintf(f, "%s\"%s\": %lu", r ? ", " : "", rx_reason_names[r], rx->rejects[r]);
    fprintf(f, "}, \"rejected_total\": %lu, \"lost_pdus\": %lu, \"after_loss\": %lu, "
            "\"reanchors\": %lu, \"contested_steps\": %lu, \"steps\": %lu},\n",
            rx_rejected_total(rx), rx->lost_pdus, rx->after_loss, rx->reanchors,
            rx->contested, rx->steps);
}

static void body(FILE *f, const node_t *n, const rx_t *rx, const bus_t *bus, int final)
{
    static const char *const modes[] = {"passive", "active", "open"};
    fprintf(f, "{\n \"flight_software\": \"edt-fsw-c\",\n \"final\": %s,\n \"cycles\": %lu,\n"
            " \"duplicate_sim_time\": %lu,\n \"send_errors\": %lu,\n \"encode_errors\": %lu,\n ",
            final ? "true" : "false", n->cycles, n->duplicates, n->send_errors,
            n->encode_errors);
    per_frame(f, "sent", n->sent);
    fprintf(f, ",\n");
    latency(f, n);
    receiver(f, rx);
    fprintf(f, " \"filter_resets\": %ld,\n \"time_faults\": %ld,\n", n->st.resets,
            n->st.time_faults);
    fprintf(f, " \"restart\": {\"kind\": \"cold\", \"reason\": \"edt-fsw-c keeps no NVM\"},\n");
    fprintf(f, " \"ground\": {\"applied\": {\"GND_OVR\": %lu, \"MODE\": %lu, \"VT_TH\": %lu, "
            "\"P_TH\": %lu}, \"law\": {\"mode\": \"%s\", \"v_tilde_threshold\": %.17g, "
            "\"power_threshold_w\": %.17g, \"ground_override\": %d}},\n",
            n->ground_applied[0], n->ground_applied[1], n->ground_applied[2],
            n->ground_applied[3], modes[n->cfg.mode % 3], n->cfg.v_tilde_threshold,
            n->cfg.power_threshold_w, n->ground_code);
    fprintf(f, " \"bus\": {\"describe\": \"%s\", \"os_drops\": %lu, \"foreign_datagrams\": %lu, "
            "\"malformed_datagrams\": %lu}\n}\n", bus->describe, (unsigned long)bus->drops,
            bus->foreign_datagrams, bus->malformed_datagrams);
}

int report_check(const char *path)
{
    char tmp[4096];
    FILE *f;
    if (path == NULL)
        return 0;
    if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp) {
        fprintf(stderr, "error: --stats-file %s: the path is too long\n", path);
        return -1;
    }
    f = fopen(tmp, "w");
    if (f == NULL) {
        fprintf(stderr, "error: --stats-file %s cannot be written: %s\n", path,
                strerror(errno));
        return -1;
    }
    fclose(f);
    remove(tmp);
    return 0;
}

void report_write(const char *path, const node_t *n, const rx_t *rx, const bus_t *bus,
                  int final)
{
    char tmp[4096];
    FILE *f;
    if (path == NULL)
        return;
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    f = fopen(tmp, "w");
    if (f == NULL) {
        fprintf(stderr, "edt-fsw-c: warning: cannot write the report %s\n", path);
        return;
    }
    body(f, n, rx, bus, final);
    if (fclose(f) != 0 || rename(tmp, path) != 0) {
        fprintf(stderr, "edt-fsw-c: warning: cannot write the report %s\n", path);
        remove(tmp);
    }
}

void report_line(const node_t *n, const rx_t *rx)
{
    double q[4];
    if (stage(n, NODE_COMPUTE, q) == 0) {
        fprintf(stderr, "edt-fsw-c: %lu cycles, %lu frames rejected, %lu send errors; no "
                "cycles\n", n->cycles, rx_rejected_total(rx), n->send_errors);
        return;
    }
    fprintf(stderr, "edt-fsw-c: %lu cycles, %lu frames rejected, %lu send errors, %ld filter "
            "resets; compute p50 %.1f / p99 %.1f / max %.1f us", n->cycles,
            rx_rejected_total(rx), n->send_errors, n->st.resets, q[1], q[2], q[3]);
    if (stage(n, NODE_TOTAL, q))
        fprintf(stderr, "; total p50 %.1f / p99 %.1f / max %.1f us", q[1], q[2], q[3]);
    fprintf(stderr, "\n");
}
