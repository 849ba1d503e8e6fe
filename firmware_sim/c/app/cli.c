/* Parsing edt-fsw-c's command line, its environment and the [fsw] table of --config. */
#define _DEFAULT_SOURCE
#include <stdio.h>

#include "cli.h"

#include <ctype.h>
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define DEFAULT_GROUP "239.255.69.84"   /* protocols/udp_host.py DEFAULT_GROUP, _PORT */
#define DEFAULT_PORT 43190

extern char **environ;

void cli_usage(FILE *out)
{
    fputs(
"usage: edt-fsw-c [-i socketcan|udp_host] [-c CHANNEL] [--bus-kwargs port=N] --key-file FILE\n"
"                 [--config FILE.toml] [--mode passive|active|open] [--v-tilde-threshold V]\n"
"                 [--power-threshold-w W] [--set FIELD=VALUE]... [--sim-period-s S]\n"
"                 [--stats-file FILE.json] [--max-cycles N] [--exit-after-idle S]\n"
"                 [--max-bus-errors N] [--help] [--version]\n"
"\n"
"Micro-EDOARD flight software in C99 (firmware_sim/c): the paper's information-form EKF\n"
"(Sec. V, Eqs. 19-33) with the bench's cold-start hypothesis bank, and the Sec. V switch law;\n"
"one cycle per authenticated SIM_TIME on the bench bus, answered with EDT_SWITCH_CMD (STEP k,\n"
"its MAC), the estimate while converged, FSW_PARAMS and FSW_HEALTH (each with its FSW_AUTH).\n"
"docs/icd.md is the contract it implements; firmware_sim/c/README.md how it is built.\n"
"\n"
"bus (edt-fsw's flags; python-can's names):\n"
"  -i, --interface IF   socketcan (a raw CAN socket: vcan0, can0) or udp_host (the bench's\n"
"                       host-only datagram bus on loopback). Env EDT_BUS_INTERFACE,\n"
"                       CAN_INTERFACE; default socketcan if /sys/class/net/vcan0 exists,\n"
"                       else udp_host\n"
"  -c, --channel CH     socketcan: the interface (default vcan0); udp_host: the IPv4 group\n"
"                       (default " DEFAULT_GROUP "). Env EDT_BUS_CHANNEL, CAN_CHANNEL\n"
"  --bus-kwargs K=V...  udp_host: port=N (default 43190; env EDT_BUS_PORT); scope=host;\n"
"                       batch=1: each cycle's frames after the command in one datagram\n"
"                       (env EDT_BUS_BATCH; lock-step runs, docs/icd.md 2.2)\n"
"  --port N             the same as --bus-kwargs port=N\n"
"\n"
"security:\n"
"  --key-file FILE      the run's key: 64 hex digits, mode 0600 (env EDT_KEY_FILE); edt-bench\n"
"                       run makes one per run; by hand: python -m protocols.secoc new-key FILE\n"
"\n"
"flight software (precedence: flag > env EDT_FSW_<FIELD> > [fsw] of --config > defaults):\n"
"  --config FILE.toml   the [fsw] table (FSWConfig fields: mode, thresholds, orbit_alt_m, TAM\n"
"                       noise, ...); default $EDT_RUN_DIR/fsw.toml when it exists (the\n"
"                       scenario's table edt-bench run --fsw writes); --config none: no file\n"
"  --mode M             passive (always closed), active (the Sec. V law), open (always open)\n"
"  --v-tilde-threshold V  open only when Vtilde (Eq. 18'') exceeds V (default 0.1)\n"
"  --power-threshold-w W  ... and the ED power exceeds W watts (default 0)\n"
"  --set FIELD=VALUE    any other field of firmware_sim.config.FSWConfig (e.g. estimator=paper)\n"
"  --sim-period-s S     the plant's step for the SIM_TIME plausibility check (env\n"
"                       EDT_STEP_S, which edt-bench run --fsw exports; default 1)\n"
"\n"
"run:\n"
"  --stats-file FILE    write a JSON report (cycles, latency, rejects) on exit and on SIGUSR1\n"
"  --max-cycles N       exit 0 after N cycles (default 0: no limit)\n"
"  --exit-after-idle S  exit 0 when no frame arrived for S s (default 0: never)\n"
"  --max-bus-errors N   exit 3 after N consecutive receive errors (default 50)\n"
"\n"
"exit codes: 0 clean exit (SIGINT, SIGTERM, --max-cycles, --exit-after-idle); 2 bad usage,\n"
"configuration, key file, or a bus that cannot be opened; 3 the bus died.\n"
"\n"
"example (what edt-bench run --fsw flies):\n"
"  edt-bench run --fsw '.build/edt-fsw-c -i {interface} -c {channel} --key-file {key_file}'\n",
          out);
}

static int fail(const char *what, const char *detail)
{
    fprintf(stderr, "error: %s%s\n", what, detail ? detail : "");
    return EXIT_USAGE;
}

static int parse_number(const char *flag, const char *text, double lo, double hi, double *out)
{
    char *end;
    double v;
    errno = 0;
    v = strtod(text, &end);
    if (errno != 0 || end == text || *end != '\0' || !(v >= lo && v <= hi)) {
        fprintf(stderr, "error: %s must be a number in %g..%g (got '%s')\n", flag, lo, hi, text);
        return EXIT_USAGE;
    }
    *out = v;
    return 0;
}

static int set_config(fsw_config_t *cfg, const char *key, const char *value, const char *where)
{
    int rc = fsw_config_set(cfg, key, value);
    if (rc == FSW_CFG_OK)
        return 0;
    fprintf(stderr, "error: %s: %s %s (got '%s')\n", where, key,
            rc == FSW_CFG_UNKNOWN_KEY ? "is not a field of the [fsw] table (FSWConfig)"
            : rc == FSW_CFG_UNSUPPORTED ? "is not supported by edt-fsw-c (cold start only)"
                                         : "has a bad value", value);
    return EXIT_USAGE;
}

static char *trim(char *s)
{
    char *e;
    while (isspace((unsigned char)*s))
        s++;
    e = s + strlen(s);
    while (e > s && isspace((unsigned char)e[-1]))
        *--e = '\0';
    return s;
}

/* The [fsw] table of a TOML file: "key = value" lines (numbers, booleans, strings). */
static int read_config(fsw_config_t *cfg, const char *path)
{
    char line[512], where[600];
    int lineno = 0, in_fsw = 0;
    FILE *fh = fopen(path, "r");
    if (fh == NULL) {
        fprintf(stderr, "error: --config %s: %s\n", path, strerror(errno));
        return EXIT_USAGE;
    }
    while (fgets(line, sizeof line, fh) != NULL) {
        char *s = trim(line), *eq, *hash;
        lineno++;
        if (*s == '#' || *s == '\0')
            continue;
        if (*s == '[') {
            in_fsw = strcmp(s, "[fsw]") == 0;
            continue;
        }
        if (!in_fsw)
            continue;
        hash = strstr(s, " #");          /* a comment after the value (not inside a string) */
        if (hash != NULL && strchr(hash, '"') == NULL && strchr(hash, '\'') == NULL)
            *hash = '\0';
        eq = strchr(s, '=');
        snprintf(where, sizeof where, "%s line %d", path, lineno);
        if (eq == NULL) {
            fclose(fh);
            return fail(where, ": expected key = value in the [fsw] table");
        }
        *eq = '\0';
        if (set_config(cfg, trim(s), trim(eq + 1), where) != 0) {
            fclose(fh);
            return EXIT_USAGE;
        }
    }
    if (ferror(fh)) {                    /* e.g. a directory: EISDIR */
        fprintf(stderr, "error: --config %s: %s\n", path, strerror(errno));
        fclose(fh);
        return EXIT_USAGE;
    }
    fclose(fh);
    return 0;
}

/* EDT_FSW_<FIELD>=value (upper case): fields this flight software does not know are named */
static int read_environment(fsw_config_t *cfg)
{
    char **e;
    for (e = environ; *e != NULL; e++) {
        char key[64], where[80];
        const char *eq = strchr(*e, '=');
        size_t i, n;
        if (strncmp(*e, "EDT_FSW_", 8) != 0 || eq == NULL)
            continue;
        n = (size_t)(eq - *e) - 8;
        if (n == 0 || n >= sizeof key)
            continue;
        for (i = 0; i < n; i++)
            key[i] = (char)tolower((unsigned char)(*e)[8 + i]);
        key[n] = '\0';
        snprintf(where, sizeof where, "environment EDT_FSW_%.*s", (int)n, *e + 8);
        if (set_config(cfg, key, eq + 1, where) != 0)
            return EXIT_USAGE;
    }
    return 0;
}

static int bus_kwarg(cli_t *cli, const char *kv)
{
    double port;
    if (strncmp(kv, "port=", 5) == 0) {
        if (parse_number("--bus-kwargs port", kv + 5, 1, 65535, &port) != 0)
            return EXIT_USAGE;
        cli->port = (int)port;
        return 0;
    }
    if (strcmp(kv, "batch=0") == 0 || strcmp(kv, "batch=1") == 0) {
        cli->batch = kv[6] == '1';
        return 0;
    }
    if (strcmp(kv, "scope=host") == 0)
        return 0;
    if (strncmp(kv, "scope=", 6) == 0)
        return fail("--bus-kwargs: edt-fsw-c is host-only on udp_host (scope=host); got ", kv);
    if (strncmp(kv, "receive_own_messages=", 21) == 0 || strncmp(kv, "bitrate=", 8) == 0)
        return 0;                      /* python-can's; meaningless here */
    return fail("--bus-kwargs: unknown option (edt-fsw-c knows port=N, batch=0|1, scope=host): ",
                kv);
}

/* a flag that takes a value: --name VALUE or --name=VALUE; 1 matched (value in *val) */
static int flag(const char *name, const char *alias, int argc, char **argv, int *i,
                const char **val, int *err)
{
    const char *a = argv[*i];
    size_t n = strlen(name);
    if (strncmp(a, name, n) == 0 && a[n] == '=') {
        *val = a + n + 1;
        return 1;
    }
    if (strcmp(a, name) != 0 && (alias == NULL || strcmp(a, alias) != 0))
        return 0;
    if (*i + 1 >= argc) {
        fprintf(stderr, "error: %s needs a value (see --help)\n", name);
        *err = 1;
        return 1;
    }
    *val = argv[++*i];
    return 1;
}

#define MAX_SETS 48
typedef struct { char key[64]; char value[128]; } set_t;

static int add_set(set_t *sets, int *nsets, const char *key, size_t key_len,
                   const char *value)
{
    if (*nsets >= MAX_SETS)
        return fail("too many configuration flags", NULL);
    if (key_len >= sizeof sets[*nsets].key || strlen(value) >= sizeof sets[*nsets].value)
        return fail("a configuration flag is too long: ", key);
    memcpy(sets[*nsets].key, key, key_len);
    sets[*nsets].key[key_len] = '\0';
    snprintf(sets[*nsets].value, sizeof sets[*nsets].value, "%s", value);
    (*nsets)++;
    return 0;
}

static int numeric(const char *flag_name, const char *v, double lo, double hi, double *out)
{
    return parse_number(flag_name, v, lo, hi, out);
}

/* one option at argv[*i]; 0, or EXIT_USAGE */
static int option(cli_t *cli, int argc, char **argv, int *i, set_t *sets, int *nsets)
{
    const char *a = argv[*i], *v = NULL;
    int err = 0;
    double x = 0.0;
    if (strcmp(a, "-h") == 0 || strcmp(a, "--help") == 0) { cli->help = 1; return 0; }
    if (strcmp(a, "--version") == 0) { cli->version = 1; return 0; }
    if (flag("--interface", "-i", argc, argv, i, &v, &err)) { cli->interface = v; }
    else if (flag("--channel", "-c", argc, argv, i, &v, &err)) { cli->channel = v; }
    else if (flag("--key-file", NULL, argc, argv, i, &v, &err)) { cli->key_file = v; }
    else if (flag("--config", NULL, argc, argv, i, &v, &err)) { cli->config_file = v; }
    else if (flag("--stats-file", NULL, argc, argv, i, &v, &err)) { cli->stats_file = v; }
    else if (flag("--port", NULL, argc, argv, i, &v, &err)) {
        if (!err && numeric("--port", v, 1, 65535, &x) != 0) return EXIT_USAGE;
        cli->port = (int)x;
    } else if (flag("--sim-period-s", NULL, argc, argv, i, &v, &err)) {
        if (!err && numeric("--sim-period-s", v, 1e-3, 1e6, &cli->sim_period_s)) return 2;
    } else if (flag("--exit-after-idle", NULL, argc, argv, i, &v, &err)) {
        if (!err && numeric("--exit-after-idle", v, 0, 1e9, &cli->exit_after_idle_s)) return 2;
    } else if (flag("--max-cycles", NULL, argc, argv, i, &v, &err)) {
        if (!err && numeric("--max-cycles", v, 0, 1e15, &x) != 0) return EXIT_USAGE;
        cli->max_cycles = (long)x;
    } else if (flag("--max-bus-errors", NULL, argc, argv, i, &v, &err)) {
        if (!err && numeric("--max-bus-errors", v, 1, 1e9, &x) != 0) return EXIT_USAGE;
        cli->max_bus_errors = (long)x;
    } else if (flag("--mode", NULL, argc, argv, i, &v, &err)) {
        if (!err) return add_set(sets, nsets, "mode", 4, v);
    } else if (flag("--v-tilde-threshold", NULL, argc, argv, i, &v, &err)) {
        if (!err) return add_set(sets, nsets, "v_tilde_threshold", 17, v);
    } else if (flag("--power-threshold-w", NULL, argc, argv, i, &v, &err)) {
        if (!err) return add_set(sets, nsets, "power_threshold_w", 17, v);
    } else if (flag("--set", NULL, argc, argv, i, &v, &err)) {
        const char *eq = err ? NULL : strchr(v, '=');
        if (err) return EXIT_USAGE;
        if (eq == NULL || eq == v)
            return fail("--set takes FIELD=VALUE, e.g. --set estimator=paper; got ", v);
        return add_set(sets, nsets, v, (size_t)(eq - v), eq + 1);
    } else if (strcmp(a, "--bus-kwargs") == 0) {
        if (*i + 1 >= argc || argv[*i + 1][0] == '-')
            return fail("--bus-kwargs needs KEY=VALUE (e.g. port=45000)", NULL);
        while (*i + 1 < argc && argv[*i + 1][0] != '-' && strchr(argv[*i + 1], '='))
            if (bus_kwarg(cli, argv[++*i]) != 0) return EXIT_USAGE;
    } else {
        fprintf(stderr, "error: unknown option '%s' (see edt-fsw-c --help)\n", a);
        return EXIT_USAGE;
    }
    return err ? EXIT_USAGE : 0;
}

/* the bus: flags > EDT_BUS_* (edt-bench --fsw) > CAN_* (python-can) > default; the plant's
 * step: --sim-period-s > EDT_STEP_S (edt-bench run --fsw) > 1 s. 0, or EXIT_USAGE. */
static int resolve_bus(cli_t *cli)
{
    const char *env;
    cli->source = "from the command line";
    if (cli->interface == NULL) {
        cli->source = "from the environment";
        if ((env = getenv("EDT_BUS_INTERFACE")) != NULL && *env)
            cli->interface = env;
        else if ((env = getenv("CAN_INTERFACE")) != NULL && *env)
            cli->interface = env;
        else {
            cli->interface = access("/sys/class/net/vcan0", F_OK) == 0 ? "socketcan"
                                                                        : "udp_host";
            cli->source = "the default";
        }
    }
    if (cli->channel == NULL) {
        if ((env = getenv("EDT_BUS_CHANNEL")) != NULL && *env)
            cli->channel = env;
        else if ((env = getenv("CAN_CHANNEL")) != NULL && *env)
            cli->channel = env;
        else
            cli->channel = strcmp(cli->interface, "socketcan") == 0 ? "vcan0" : DEFAULT_GROUP;
    }
    if (cli->port == 0 && (env = getenv("EDT_BUS_PORT")) != NULL && *env) {
        double x;
        if (numeric("EDT_BUS_PORT", env, 1, 65535, &x) != 0)
            return EXIT_USAGE;
        cli->port = (int)x;
    }
    if (cli->port == 0)
        cli->port = DEFAULT_PORT;
    if (cli->batch < 0) {
        env = getenv("EDT_BUS_BATCH");
        if (env != NULL && *env && strcmp(env, "0") != 0 && strcmp(env, "1") != 0)
            return fail("EDT_BUS_BATCH must be 0 or 1, not ", env);
        cli->batch = env != NULL && strcmp(env, "1") == 0;
    }
    if (cli->key_file == NULL && (env = getenv("EDT_KEY_FILE")) != NULL && *env)
        cli->key_file = env;
    if (cli->sim_period_s == 0.0 && (env = getenv("EDT_STEP_S")) != NULL && *env &&
        numeric("EDT_STEP_S", env, 1e-3, 1e6, &cli->sim_period_s) != 0)
        return EXIT_USAGE;
    if (cli->sim_period_s == 0.0)
        cli->sim_period_s = 1.0;
    return 0;
}

/* --config none: no file; no --config: the run folder's fsw.toml when there is one */
static void default_config(cli_t *cli)
{
    const char *dir = getenv("EDT_RUN_DIR");
    if (cli->config_file != NULL) {
        if (strcmp(cli->config_file, "none") == 0)
            cli->config_file = NULL;
        return;
    }
    if (dir == NULL || *dir == '\0')
        return;
    if (snprintf(cli->run_config, sizeof cli->run_config, "%s/fsw.toml", dir) <
            (int)sizeof cli->run_config && access(cli->run_config, F_OK) == 0)
        cli->config_file = cli->run_config;
}

int cli_parse(cli_t *cli, int argc, char **argv)
{
    set_t sets[MAX_SETS];
    int nsets = 0, i, k;
    const char *bad_key = NULL;
    memset(cli, 0, sizeof *cli);
    cli->max_bus_errors = 50;
    cli->batch = -1;
    fsw_config_default(&cli->cfg);
    for (i = 1; i < argc; i++) {
        if (option(cli, argc, argv, &i, sets, &nsets) != 0)
            return EXIT_USAGE;
        if (cli->help || cli->version)
            return 0;
    }
    if (resolve_bus(cli) != 0)
        return EXIT_USAGE;
    if (strcmp(cli->interface, "socketcan") != 0 && strcmp(cli->interface, "udp_host") != 0)
        return fail("unknown CAN interface (edt-fsw-c knows socketcan and udp_host): ",
                    cli->interface);
    default_config(cli);
    if (cli->config_file != NULL && read_config(&cli->cfg, cli->config_file) != 0)
        return EXIT_USAGE;
    if (read_environment(&cli->cfg) != 0)
        return EXIT_USAGE;
    for (k = 0; k < nsets; k++)
        if (set_config(&cli->cfg, sets[k].key, sets[k].value, "command line") != 0)
            return EXIT_USAGE;
    if (fsw_config_check(&cli->cfg, &bad_key) != FSW_CFG_OK)
        return fail("the configuration is not valid: check ", bad_key);
    return 0;
}
