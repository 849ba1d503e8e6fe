/* The command line of edt-fsw-c: edt-fsw's bus flags and the flight software's options. */
#ifndef EDT_CLI_H
#define EDT_CLI_H

#include <stdio.h>

#include "fsw_core.h"

#define EXIT_CLEAN 0
#define EXIT_USAGE 2      /* bad flag, configuration, key file or bus that cannot be opened */
#define EXIT_BUS_DIED 3   /* --max-bus-errors consecutive receive errors */

typedef struct {
    const char *interface;        /* socketcan | udp_host */
    const char *channel;
    int port;                     /* udp_host */
    int batch;                    /* udp_host: 1 the cycle's frames batched, 0 not, -1 unset */
    const char *key_file;
    const char *config_file;      /* TOML with an [fsw] table; NULL: none */
    char run_config[512];         /* $EDT_RUN_DIR/fsw.toml when --config is not given */
    const char *stats_file;
    double sim_period_s;
    double exit_after_idle_s;
    long max_cycles;
    long max_bus_errors;
    int help, version;
    fsw_config_t cfg;             /* resolved: flags > EDT_FSW_* env > --config > defaults */
    const char *source;           /* where the bus came from, for the start-up line */
} cli_t;

/* 0 parsed (cli->help / ->version may be set), or EXIT_USAGE with the reason printed as
 * "error: ..." on stderr. */
int cli_parse(cli_t *cli, int argc, char **argv);
void cli_usage(FILE *out);

#endif
