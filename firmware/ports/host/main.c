/*
 * host/main.c - the board core as a POSIX program: the wire protocol on stdin/stdout, or on a
 * serial device or pty given with --port DEV (termios raw mode).  Software in the loop: the
 * same core/ and the same port loop as the boards.
 *
 *   swarmform-board [--port DEV] [--id BOARD_ID] [--timeout LAYER_MS]
 *
 * Exits 0 when the link closes (EOF on stdin, the pty's other side gone), 2 on bad arguments.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "port_loop.h"

typedef struct {
    int in, out;
} link_t;

static int link_read(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    link_t *l = ctx;
    struct pollfd p;
    ssize_t n;
    int r;
    p.fd = l->in;
    p.events = POLLIN;
    p.revents = 0;
    r = poll(&p, 1, (int)wait_ms);
    if (r < 0) {
        return errno == EINTR ? 0 : -1;
    }
    if (r == 0) {
        return 0;
    }
    n = read(l->in, buf, cap);
    if (n < 0) {
        return (errno == EINTR || errno == EAGAIN) ? 0 : -1;
    }
    return n == 0 ? -1 : (int)n;
}

static void link_write(void *ctx, const uint8_t *buf, size_t len)
{
    link_t *l = ctx;
    while (len > 0) {
        ssize_t n = write(l->out, buf, len);
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN) {
                continue;
            }
            return; /* the other side is gone; the next read says so */
        }
        buf += n;
        len -= (size_t)n;
    }
}

static uint32_t now_ms(void *ctx)
{
    struct timespec t;
    (void)ctx;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint32_t)((uint64_t)t.tv_sec * 1000u + (uint64_t)t.tv_nsec / 1000000u);
}

static int open_port(const char *dev)
{
    struct termios t;
    int fd = open(dev, O_RDWR | O_NOCTTY);
    if (fd < 0) {
        perror(dev);
        return -1;
    }
    if (tcgetattr(fd, &t) == 0) { /* raw: what cfmakeraw does, spelled out (it is not POSIX) */
        t.c_iflag &= ~(tcflag_t)(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON | IXOFF);
        t.c_oflag &= ~(tcflag_t)OPOST;
        t.c_lflag &= ~(tcflag_t)(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
        t.c_cflag &= ~(tcflag_t)(CSIZE | PARENB | CSTOPB);
        t.c_cflag |= (tcflag_t)(CS8 | CREAD | CLOCAL);
        t.c_cc[VMIN] = 1;
        t.c_cc[VTIME] = 0;
        cfsetispeed(&t, B115200);
        cfsetospeed(&t, B115200);
        if (tcsetattr(fd, TCSANOW, &t) != 0) {
            perror("tcsetattr");
            close(fd);
            return -1;
        }
    }
    return fd;
}

static board_t board;
static proto_rx_t rx;

int main(int argc, char **argv)
{
    const char *port = NULL;
    unsigned long id = 1, timeout = 20;
    link_t l;
    port_io_t io;
    int i;
    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--port") == 0 && i + 1 < argc) {
            port = argv[++i];
        } else if (strcmp(argv[i], "--id") == 0 && i + 1 < argc) {
            id = strtoul(argv[++i], NULL, 0);
        } else if (strcmp(argv[i], "--timeout") == 0 && i + 1 < argc) {
            timeout = strtoul(argv[++i], NULL, 0);
        } else {
            fprintf(stderr, "usage: %s [--port DEV] [--id BOARD_ID] [--timeout LAYER_MS]\n", argv[0]);
            return 2;
        }
    }
    signal(SIGPIPE, SIG_IGN);
    l.in = 0;
    l.out = 1;
    if (port != NULL) {
        l.in = l.out = open_port(port);
        if (l.in < 0) {
            return 1;
        }
    }
    board_init(&board, (uint32_t)id, (uint32_t)timeout);
    proto_rx_init(&rx);
    io.read = link_read;
    io.write = link_write;
    io.now_ms = now_ms;
    io.frame_in = NULL; /* one link */
    io.ctx = &l;
    port_loop(&board, &rx, &io);
    return 0;
}
