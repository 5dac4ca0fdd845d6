/* main_native.c: the C firmware as a Linux process. Its CAN is SocketCAN (`--socketcan vcan0`)
 * or an SLCAN line on a loopback TCP port it listens on (`--slcan-listen PORT`: the bench
 * connects with python-can's slcan interface, as it does to the emulated Cortex-M4's UART).
 *
 *   fw-native (--socketcan IFACE | --slcan-listen PORT) [--lockstep]
 *
 * Its commands come only from the bus (the command computer's OP_CMD and OP_PARAM). Without
 * --lockstep the step is timed (StepTimeUs) and a 1 s SYNC watchdog on the monotonic clock
 * fails safe; with it SYNC is the only clock, as for the Python firmware process. Bad
 * arguments: one line, exit 2. SIGTERM ends it. */
#define _DEFAULT_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "fw_app.h"
#include "fw_slcan.h"

static volatile sig_atomic_t stopping;
static int fd = -1;
static int slcan;
static fw_node_t node;
static fw_slcan_t sl;

static void on_term(int sig) { (void)sig; stopping = 1; }

static int64_t mono_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static void write_all(const char *p, size_t n)
{
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w < 0) {
            if (errno == EINTR) continue;
            stopping = 1;
            return;
        }
        p += w;
        n -= (size_t)w;
    }
}

static void send_frame(void *ctx, const fw_frame_t *f)
{
    (void)ctx;
    if (slcan) {
        char line[24];
        uint32_t n = fw_slcan_format(f, line);
        if (sl.open) write_all(line, n);
    } else {
        struct can_frame cf;
        memset(&cf, 0, sizeof(cf));
        cf.can_id = f->id;
        cf.can_dlc = f->dlc;
        memcpy(cf.data, f->data, f->dlc);
        write_all((const char *)&cf, sizeof(cf));
    }
}

static int usage(const char *why)
{
    fprintf(stderr, "fw-native: %s (usage: fw-native (--socketcan IFACE | --slcan-listen PORT) "
            "[--lockstep])\n", why);
    return 2;
}

static int open_socketcan(const char *ifname)
{
    struct sockaddr_can addr;
    unsigned int index = if_nametoindex(ifname);
    int s;
    if (index == 0) return -1;
    s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) return -1;
    memset(&addr, 0, sizeof(addr));
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)index;
    if (bind(s, (struct sockaddr *)&addr, sizeof(addr)) < 0) { close(s); return -1; }
    return s;
}

static int accept_slcan(int port)
{
    struct sockaddr_in a;
    int one = 1, ls, s;
    ls = socket(AF_INET, SOCK_STREAM, 0);
    if (ls < 0) return -1;
    setsockopt(ls, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
    memset(&a, 0, sizeof(a));
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK); /* loopback only */
    if (bind(ls, (struct sockaddr *)&a, sizeof(a)) < 0 || listen(ls, 1) < 0) {
        close(ls);
        return -1;
    }
    printf("fw-native: listening on 127.0.0.1:%d\n", port);
    fflush(stdout);
    s = accept(ls, NULL, NULL);
    close(ls);
    if (s >= 0) setsockopt(s, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
    return s;
}

int main(int argc, char **argv)
{
    const char *iface = NULL;
    int port = -1, lockstep = 0, i;
    int64_t last_sync, reported;
    struct sigaction sa;
    for (i = 1; i < argc; ++i) {
        if (!strcmp(argv[i], "--socketcan") && i + 1 < argc) iface = argv[++i];
        else if (!strcmp(argv[i], "--slcan-listen") && i + 1 < argc) {
            char *end;
            long v = strtol(argv[++i], &end, 10);
            if (*end || v < 1 || v > 65535) return usage("--slcan-listen needs a port 1..65535");
            port = (int)v;
        } else if (!strcmp(argv[i], "--lockstep")) lockstep = 1;
        else return usage("unknown argument");
    }
    if ((iface == NULL) == (port < 0)) return usage("name one bus");
    fw_node_init(&node, &fw_image, send_frame, NULL);
    if (node.img == NULL) fprintf(stderr, "fw-native: refusing image: CRC mismatch\n");
    if (!lockstep) node.now_ns = mono_ns;
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_term;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    if (iface != NULL) {
        fd = open_socketcan(iface);
        if (fd < 0) {
            fprintf(stderr, "fw-native: cannot open SocketCAN %s (%s)\n", iface, strerror(errno));
            return 2;
        }
        fw_node_boot_up(&node);
    } else {
        slcan = 1;
        fd = accept_slcan(port);
        if (fd < 0) {
            fprintf(stderr, "fw-native: cannot listen on 127.0.0.1:%d (%s)\n", port,
                    strerror(errno));
            return 2;
        }
    }
    last_sync = reported = mono_ns();
    while (!stopping) {
        struct pollfd p;
        int r;
        p.fd = fd;
        p.events = POLLIN;
        r = poll(&p, 1, 100);
        if (r < 0 && errno != EINTR) break;
        if (r > 0) {
            if (slcan) {
                uint8_t buf[512];
                ssize_t n = read(fd, buf, sizeof(buf)), k;
                if (n <= 0) break; /* the bench closed the line */
                for (k = 0; k < n; ++k) {
                    fw_frame_t f;
                    int got = fw_slcan_feed(&sl, buf[k], &f);
                    if (got == 1 && fw_node_handle(&node, &f)) last_sync = reported = mono_ns();
                    else if (got == 2) { write_all("\r", 1); fw_node_boot_up(&node); }
                    else if (got == 3) write_all("\r", 1);
                }
            } else {
                struct can_frame cf;
                fw_frame_t f;
                ssize_t n = read(fd, &cf, sizeof(cf));
                if (n != (ssize_t)sizeof(cf)) continue;
                f.id = cf.can_id & CAN_SFF_MASK;
                f.ext = (cf.can_id & CAN_EFF_FLAG) != 0;
                f.rtr = (cf.can_id & CAN_RTR_FLAG) != 0;
                if (cf.can_id & CAN_ERR_FLAG) f.rtr = 1; /* refused as malformed */
                if (f.ext) f.id = cf.can_id & CAN_EFF_MASK;
                f.dlc = cf.can_dlc > 8 ? 8 : cf.can_dlc;
                memset(f.data, 0, sizeof(f.data));
                memcpy(f.data, cf.data, f.dlc);
                if (fw_node_handle(&node, &f)) last_sync = reported = mono_ns();
            }
        }
        if (!lockstep) { /* the SYNC watchdog, in wall time */
            int64_t now = mono_ns();
            if (now - last_sync > 1000000000 && now - reported > 1000000000) {
                fw_node_sync_lost(&node);
                reported = now;
            }
        }
    }
    close(fd);
    return 0;
}
