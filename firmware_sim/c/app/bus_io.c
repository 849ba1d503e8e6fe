/* Receiving and sending on the two backends of bus.h. */
#define _DEFAULT_SOURCE
#include "bus.h"

#include <errno.h>
#include <linux/can.h>
#include <netinet/in.h>
#include <poll.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#ifndef SO_RXQ_OVFL
#define SO_RXQ_OVFL 40
#endif

#define HEADER_BYTES 10u   /* b"EDT1" | flags u8 | dlc u8 | arbitration_id u32 LE */

static long now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long)ts.tv_sec * 1000L + ts.tv_nsec / 1000000L;
}

/* The ancillary data of one received message: the drop count, the arrival interface. */
static int read_cmsgs(bus_t *b, struct msghdr *mh)
{
    struct cmsghdr *c;
    int ifindex = -1;
    for (c = CMSG_FIRSTHDR(mh); c != NULL; c = CMSG_NXTHDR(mh, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_RXQ_OVFL) {
            uint32_t drops;
            memcpy(&drops, CMSG_DATA(c), sizeof drops);
            if (drops > b->drops)
                b->drops = drops;
        } else if (c->cmsg_level == IPPROTO_IP && c->cmsg_type == IP_PKTINFO) {
            struct in_pktinfo info;
            memcpy(&info, CMSG_DATA(c), sizeof info);
            ifindex = info.ipi_ifindex;
        }
    }
    return ifindex;
}

/* One message of either backend into buf, its sender in *from when from is not NULL: its
 * length (the drop count read), or -1 with errno; *ifindex its arrival interface (-1: not
 * known). */
static ssize_t recv_one(bus_t *b, void *buf, size_t size, struct sockaddr_in *from,
                        int *ifindex)
{
    char control[256];
    struct iovec iov = {buf, size};
    struct msghdr mh;
    ssize_t got;
    memset(&mh, 0, sizeof mh);
    if (from) {
        mh.msg_name = from;
        mh.msg_namelen = sizeof *from;
    }
    mh.msg_iov = &iov;
    mh.msg_iovlen = 1;
    mh.msg_control = control;
    mh.msg_controllen = sizeof control;
    got = recvmsg(b->rx, &mh, 0);
    if (got >= 0)
        *ifindex = read_cmsgs(b, &mh);
    return got;
}

/* One SocketCAN frame: 1 taken, 0 not a classical frame (skipped), -1 error. */
static int take_socketcan(bus_t *b, bus_frame_t *f)
{
    struct can_frame cf;
    int ifindex;
    ssize_t got = recv_one(b, &cf, sizeof cf, NULL, &ifindex);
    if (got < 0)
        return errno == EAGAIN || errno == EINTR ? 0 : -1;
    if ((size_t)got != sizeof cf)
        return 0;
    f->flags = (uint8_t)(((cf.can_id & CAN_EFF_FLAG) ? BUS_FLAG_EXT : 0) |
                         ((cf.can_id & CAN_RTR_FLAG) ? BUS_FLAG_RTR : 0) |
                         ((cf.can_id & CAN_ERR_FLAG) ? BUS_FLAG_ERR : 0));
    f->id = cf.can_id & ((cf.can_id & CAN_EFF_FLAG) ? CAN_EFF_MASK : CAN_SFF_MASK);
    f->dlc = cf.can_dlc;
    f->len = cf.can_dlc > 8 ? 8 : cf.can_dlc;
    memcpy(f->data, cf.data, f->len);
    return 1;
}

/* The next frame of the batch being read into f; 1, or 0 when none is left. */
static int next_batched(bus_t *b, bus_frame_t *f)
{
    const uint8_t *r;
    if (b->in_next >= b->in_n)
        return 0;
    r = b->in + BUS_RECORD_BYTES * b->in_next++;
    f->flags = 0;
    f->dlc = f->len = 8;
    f->id = (uint32_t)r[6] | (uint32_t)r[7] << 8 | (uint32_t)r[8] << 16 | (uint32_t)r[9] << 24;
    memcpy(f->data, r + HEADER_BYTES, 8);
    return 1;
}

/* A batch datagram (2..BUS_BATCH_MAX records of b"EDT1", flags 0, DLC 8, a standard ID,
 * back to back) kept for next_batched: 1, or 0 when it is not a well-formed batch. */
static int keep_batch(bus_t *b, const uint8_t *dgram, size_t got)
{
    size_t n = got / BUS_RECORD_BYTES, i;
    if (got % BUS_RECORD_BYTES || n < 2 || n > BUS_BATCH_MAX)
        return 0;
    for (i = 0; i < n; i++) {
        const uint8_t *r = dgram + BUS_RECORD_BYTES * i;
        if (memcmp(r, "EDT1", 4) != 0 || r[4] != 0 || r[5] != 8 || r[8] || r[9] || r[7] > 7)
            return 0;
    }
    memcpy(b->in, dgram, got);
    b->in_n = (unsigned)n;
    b->in_next = 0;
    return 1;
}

/* One udp_host datagram: 1 a frame, 0 skipped (own, foreign, malformed), -1 error. */
static int take_udp(bus_t *b, bus_frame_t *f)
{
    uint8_t dgram[BUS_RECORD_BYTES * BUS_BATCH_MAX + 1];
    struct sockaddr_in from;
    int ifindex;
    ssize_t got = recv_one(b, dgram, sizeof dgram, &from, &ifindex);
    if (got < 0)
        return errno == EAGAIN || errno == EINTR ? 0 : -1;
    if (ifindex != b->lo_index) {           /* not from this host: refused */
        b->foreign_datagrams++;
        return 0;
    }
    if (from.sin_addr.s_addr == b->own_addr && from.sin_port == b->own_port)
        return 0;                           /* this bus's own frame */
    if ((size_t)got >= 2 * BUS_RECORD_BYTES && (size_t)got % BUS_RECORD_BYTES == 0) {
        if (keep_batch(b, dgram, (size_t)got))
            return next_batched(b, f);
        b->malformed_datagrams++;
        return 0;
    }
    if ((size_t)got < HEADER_BYTES || (size_t)got > HEADER_BYTES + 64 ||
        memcmp(dgram, "EDT1", 4) != 0) {
        b->malformed_datagrams++;           /* not in the bus's format (the receive rules
                                               judge the frame: a CAN FD one is bad_dlc) */
        return 0;
    }
    f->flags = dgram[4];
    f->dlc = dgram[5];
    f->id = (uint32_t)dgram[6] | (uint32_t)dgram[7] << 8 | (uint32_t)dgram[8] << 16 |
            (uint32_t)dgram[9] << 24;
    f->len = (uint8_t)(got - HEADER_BYTES);
    memcpy(f->data, dgram + HEADER_BYTES, f->len);
    return 1;
}

int bus_recv(bus_t *b, bus_frame_t *f, int timeout_ms)
{
    long end = now_ms() + timeout_ms;
    if (next_batched(b, f))                 /* the rest of a batch first */
        return 1;
    for (;;) {
        struct pollfd p = {b->rx, POLLIN, 0};
        long left = end - now_ms();
        int ready, got;
        ready = poll(&p, 1, left > 0 ? (int)left : 0);
        if (ready < 0)
            return errno == EINTR ? 0 : -1;
        if (ready == 0)
            return 0;
        if (p.revents & POLLNVAL) {
            errno = EBADF;
            return -1;
        }
        if (p.revents & POLLERR) {       /* e.g. the CAN interface went down: read and clear
                                            the socket's error, so that it recovers with it */
            int e = 0;
            socklen_t len = sizeof e;
            getsockopt(b->rx, SOL_SOCKET, SO_ERROR, &e, &len);
            errno = e ? e : EIO;
            return -1;
        }
        got = b->kind == BUS_SOCKETCAN ? take_socketcan(b, f) : take_udp(b, f);
        if (got != 0)
            return got;
        if (now_ms() >= end)
            return 0;
    }
}

static int send_datagram(bus_t *b, const uint8_t *dgram, size_t len)
{
    struct sockaddr_in to;
    memset(&to, 0, sizeof to);
    to.sin_family = AF_INET;
    to.sin_addr.s_addr = b->group;
    to.sin_port = b->port;
    return sendto(b->tx, dgram, len, 0, (struct sockaddr *)&to, sizeof to) == (ssize_t)len
        ? 0 : -1;
}

int bus_send(bus_t *b, const bus_frame_t *f)
{
    if (b->kind == BUS_SOCKETCAN) {
        struct can_frame cf;
        memset(&cf, 0, sizeof cf);
        cf.can_id = f->id | ((f->flags & BUS_FLAG_EXT) ? CAN_EFF_FLAG : 0);
        cf.can_dlc = f->len > 8 ? 8 : f->len;
        memcpy(cf.data, f->data, cf.can_dlc);
        return write(b->tx, &cf, sizeof cf) == (ssize_t)sizeof cf ? 0 : -1;
    } else {
        uint8_t dgram[HEADER_BYTES + 64];
        size_t len = f->len > 64 ? 64 : f->len;
        memcpy(dgram, "EDT1", 4);
        dgram[4] = f->flags;
        dgram[5] = f->dlc;
        dgram[6] = (uint8_t)f->id;
        dgram[7] = (uint8_t)(f->id >> 8);
        dgram[8] = (uint8_t)(f->id >> 16);
        dgram[9] = (uint8_t)(f->id >> 24);
        memcpy(dgram + HEADER_BYTES, f->data, len);
        return send_datagram(b, dgram, HEADER_BYTES + len);
    }
}

unsigned bus_flush(bus_t *b)
{
    unsigned n = b->out_n;
    b->out_n = 0;
    if (n == 0)
        return 0;
    return send_datagram(b, b->out, BUS_RECORD_BYTES * n) == 0 ? 0 : n;
}

unsigned bus_put(bus_t *b, const bus_frame_t *f)
{
    unsigned failed = 0;
    uint8_t *r;
    if (b->kind != BUS_UDP_HOST || f->flags != 0 || f->dlc != 8 || f->len != 8 ||
        f->id > 0x7FFu) {
        failed = bus_flush(b);
        return failed + (bus_send(b, f) == 0 ? 0u : 1u);
    }
    if (b->out_n == BUS_BATCH_MAX)
        failed = bus_flush(b);
    r = b->out + BUS_RECORD_BYTES * b->out_n++;
    memcpy(r, "EDT1", 4);
    r[4] = 0;
    r[5] = 8;
    r[6] = (uint8_t)f->id;
    r[7] = (uint8_t)(f->id >> 8);
    r[8] = r[9] = 0;
    memcpy(r + HEADER_BYTES, f->data, 8);
    return failed;
}

void bus_close(bus_t *b)
{
    if (b->rx >= 0)
        close(b->rx);
    if (b->tx >= 0 && b->tx != b->rx)
        close(b->tx);
    b->rx = b->tx = -1;
}
