/* The two backends of bus.h. */
#define _DEFAULT_SOURCE
#include "bus.h"

#include <arpa/inet.h>
#include <errno.h>
#include <linux/can.h>
#include <net/if.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#ifndef IP_MULTICAST_ALL
#define IP_MULTICAST_ALL 49
#endif
#ifndef SO_RXQ_OVFL
#define SO_RXQ_OVFL 40
#endif

/* the receive buffer the bench's nodes ask for (protocols/bus.py RCVBUF_BYTES) */
#define RCVBUF_BYTES (4 * 1024 * 1024)

static void enlarge_rcvbuf(int fd)
{
    int size = RCVBUF_BYTES;
    setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &size, sizeof size);
}

static int open_socketcan(bus_t *b, const char *channel, char *err, size_t n)
{
    struct sockaddr_can addr;
    struct ifreq ifr;
    int one = 1;
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        snprintf(err, n, "socketcan: cannot open a CAN_RAW socket: %s%s", strerror(errno),
                 errno == EAFNOSUPPORT ? " (this kernel has no SocketCAN: sudo modprobe "
                 "can-raw vcan, or use -i udp_host)" : "");
        return -1;
    }
    memset(&ifr, 0, sizeof ifr);
    if (strlen(channel) >= sizeof ifr.ifr_name) {
        snprintf(err, n, "socketcan: interface name %s is too long", channel);
        close(fd);
        return -1;
    }
    strcpy(ifr.ifr_name, channel);
    if (ioctl(fd, SIOCGIFINDEX, &ifr) < 0) {
        snprintf(err, n, "socketcan interface '%s' does not exist on this host (%s); create "
                 "it (sudo modprobe vcan; sudo ip link add dev %s type vcan; sudo ip link set "
                 "up %s) or use -i udp_host", channel, strerror(errno), channel, channel);
        close(fd);
        return -1;
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        snprintf(err, n, "socketcan: cannot bind to %s: %s", channel, strerror(errno));
        close(fd);
        return -1;
    }
    setsockopt(fd, SOL_SOCKET, SO_RXQ_OVFL, &one, sizeof one);
    enlarge_rcvbuf(fd);
    b->rx = b->tx = fd;
    snprintf(b->describe, sizeof b->describe, "bus: socketcan on %s, the CAN device's own "
             "reach (vcan: this host's kernel only)", channel);
    return 0;
}

static int udp_tx(bus_t *b, char *err, size_t n)
{
    struct ip_mreqn mreq;
    struct sockaddr_in me;
    socklen_t len = sizeof me;
    unsigned char ttl = 0, loop = 1;
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    memset(&mreq, 0, sizeof mreq);
    mreq.imr_ifindex = b->lo_index;
    memset(&me, 0, sizeof me);
    me.sin_family = AF_INET;
    me.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    /* hop limit 0: the kernel delivers to local members and transmits nothing; no
     * SO_REUSEADDR: the address is this bus's alone, so a datagram from it is its own */
    if (fd < 0 || setsockopt(fd, IPPROTO_IP, IP_MULTICAST_TTL, &ttl, sizeof ttl) < 0 ||
        setsockopt(fd, IPPROTO_IP, IP_MULTICAST_LOOP, &loop, sizeof loop) < 0 ||
        setsockopt(fd, IPPROTO_IP, IP_MULTICAST_IF, &mreq, sizeof mreq) < 0 ||
        bind(fd, (struct sockaddr *)&me, sizeof me) < 0 ||
        getsockname(fd, (struct sockaddr *)&me, &len) < 0) {
        snprintf(err, n, "udp_host: cannot open the send socket: %s", strerror(errno));
        if (fd >= 0)
            close(fd);
        return -1;
    }
    b->tx = fd;
    b->own_addr = me.sin_addr.s_addr;
    b->own_port = me.sin_port;
    return 0;
}

static int udp_rx(bus_t *b, char *err, size_t n)
{
    struct ip_mreqn mreq;
    struct sockaddr_in at;
    int one = 1, zero = 0;
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    memset(&at, 0, sizeof at);
    at.sin_family = AF_INET;
    at.sin_addr.s_addr = b->group;          /* the group, not the wildcard: no unicast */
    at.sin_port = b->port;
    memset(&mreq, 0, sizeof mreq);
    mreq.imr_multiaddr.s_addr = b->group;
    mreq.imr_ifindex = b->lo_index;         /* joined on loopback only */
    if (fd < 0 || setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) < 0 ||
        setsockopt(fd, IPPROTO_IP, IP_MULTICAST_ALL, &zero, sizeof zero) < 0 ||
        bind(fd, (struct sockaddr *)&at, sizeof at) < 0 ||
        setsockopt(fd, IPPROTO_IP, IP_ADD_MEMBERSHIP, &mreq, sizeof mreq) < 0 ||
        setsockopt(fd, IPPROTO_IP, IP_PKTINFO, &one, sizeof one) < 0 ||
        setsockopt(fd, SOL_SOCKET, SO_RXQ_OVFL, &one, sizeof one) < 0) {
        snprintf(err, n, "udp_host: cannot open group %s port %u (host): %s",
                 inet_ntoa(at.sin_addr), (unsigned)ntohs(b->port), strerror(errno));
        if (fd >= 0)
            close(fd);
        return -1;
    }
    enlarge_rcvbuf(fd);
    b->rx = fd;
    return 0;
}

static int open_udp(bus_t *b, const char *channel, int port, char *err, size_t n)
{
    struct in_addr group;
    if (inet_pton(AF_INET, channel, &group) != 1 || (ntohl(group.s_addr) >> 28) != 0xEu) {
        snprintf(err, n, "udp_host: channel %s is not an IPv4 multicast group (224.0.0.0/4), "
                 "e.g. 239.255.69.84", channel);
        return -1;
    }
    if (port < 1 || port > 65535) {
        snprintf(err, n, "udp_host: port must be 1..65535 (got %d)", port);
        return -1;
    }
    b->group = group.s_addr;
    b->port = htons((uint16_t)port);
    b->lo_index = (int)if_nametoindex("lo");
    if (b->lo_index <= 0) {
        snprintf(err, n, "udp_host: no loopback interface 'lo'");
        return -1;
    }
    if (udp_tx(b, err, n) != 0)
        return -1;
    if (udp_rx(b, err, n) != 0) {
        close(b->tx);
        return -1;
    }
    snprintf(b->describe, sizeof b->describe, "bus: udp_host on %s port %d, host-only "
             "(loopback, hop limit 0, datagrams from other hosts refused)", channel, port);
    return 0;
}

int bus_open(bus_t *b, const char *interface, const char *channel, int port, char *err,
             size_t err_len)
{
    memset(b, 0, sizeof *b);
    b->rx = b->tx = -1;
    if (strcmp(interface, "socketcan") == 0) {
        b->kind = BUS_SOCKETCAN;
        return open_socketcan(b, channel, err, err_len);
    }
    if (strcmp(interface, "udp_host") == 0) {
        b->kind = BUS_UDP_HOST;
        return open_udp(b, channel, port, err, err_len);
    }
    snprintf(err, err_len, "unknown CAN interface '%s'; this flight software knows socketcan "
             "and udp_host", interface);
    return -1;
}
