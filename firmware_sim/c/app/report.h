/* edt-fsw-c's report: JSON in --stats-file (on exit and on SIGUSR1) and one line on stderr. */
#ifndef EDT_REPORT_H
#define EDT_REPORT_H

#include "bus.h"
#include "node.h"
#include "rx.h"

/* 0 when --stats-file (NULL: none) can be written (its .tmp created and removed), else -1
 * with an error: line: checked before the loop, so no run ends with its report lost. */
int report_check(const char *path);
void report_write(const char *path, const node_t *n, const rx_t *rx, const bus_t *bus,
                  int final);
void report_line(const node_t *n, const rx_t *rx);

#endif
