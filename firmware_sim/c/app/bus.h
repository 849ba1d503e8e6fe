/* The bench bus for the C flight software: SocketCAN (raw socket, e.g. vcan0, can0) or the
 * bench's host-only udp_host datagram bus (protocols/udp_host.py). Like SocketCAN with
 * receive_own_messages off, a bus never hands back the frames it sent itself. */
#ifndef EDT_BUS_H
#define EDT_BUS_H

#include <stddef.h>
#include <stdint.h>

#define BUS_FLAG_EXT 1u   /* the udp_host datagram's flag bits (protocols/udp_host.py) */
#define BUS_FLAG_RTR 2u
#define BUS_FLAG_ERR 4u
#define BUS_FLAG_FD 8u

typedef struct {
    uint32_t id;          /* 11 or 29 bits */
    uint8_t flags;        /* BUS_FLAG_* */
    uint8_t dlc;
    uint8_t len;          /* data bytes present */
    uint8_t data[64];
} bus_frame_t;

typedef enum { BUS_SOCKETCAN, BUS_UDP_HOST } bus_kind_t;

/* udp_host: one classical 8-byte data frame's datagram (b"EDT1" | flags | dlc | id | data),
 * and the most of them one batch datagram carries (docs/icd.md 2.2). */
#define BUS_RECORD_BYTES 18u
#define BUS_BATCH_MAX 16u

typedef struct {
    bus_kind_t kind;
    int rx;               /* receive socket (SocketCAN: the one socket) */
    int tx;               /* udp_host: the send socket; SocketCAN: = rx */
    int lo_index;         /* udp_host: loopback's interface index */
    uint32_t own_addr;    /* udp_host: the send socket's address and port (network order) */
    uint16_t own_port;
    uint32_t group;       /* udp_host: group and port (network order) */
    uint16_t port;
    uint32_t drops;       /* the kernel's receive-queue drop count (SO_RXQ_OVFL) */
    unsigned long foreign_datagrams;   /* udp_host: not from loopback, refused */
    unsigned long malformed_datagrams; /* udp_host: not in the bus's format */
    uint8_t in[BUS_RECORD_BYTES * BUS_BATCH_MAX];   /* udp_host: the batch being read */
    unsigned in_n, in_next;                         /* its frames, the next one to hand out */
    int batch;                                      /* udp_host: the node batches its sends */
    uint8_t out[BUS_RECORD_BYTES * BUS_BATCH_MAX];  /* udp_host: frames put, not yet sent */
    unsigned out_n;
    char describe[200];   /* one line: the bus and its scope */
} bus_t;

/* interface "socketcan" (channel: an interface name) or "udp_host" (channel: an IPv4
 * multicast group, port 1..65535). 0, or -1 with the reason in err. */
int bus_open(bus_t *b, const char *interface, const char *channel, int port, char *err,
             size_t err_len);
/* 1 a frame, 0 nothing within timeout_ms, -1 a receive error (errno set). */
int bus_recv(bus_t *b, bus_frame_t *f, int timeout_ms);
/* 0 sent, -1 not (errno set). */
int bus_send(bus_t *b, const bus_frame_t *f);
/* Queue a frame for bus_flush (udp_host, a classical 8-byte data frame: sent with the others
 * in one batch datagram; otherwise, and when the batch is full, what is queued goes first).
 * Returns the frames that failed to go meanwhile (0 or more). */
unsigned bus_put(bus_t *b, const bus_frame_t *f);
/* Send the frames queued, in order, in one datagram (one frame: its own datagram). Returns
 * the frames that failed (0: all sent). */
unsigned bus_flush(bus_t *b);
void bus_close(bus_t *b);

#endif
