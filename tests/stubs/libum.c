/* A stand-in for Sensapex's libum (the C library inside the `sensapex` wheel): the functions that sensapex
 * 1.504.3's Python wrapper calls, over simulated uMp manipulators and without any network traffic.
 *
 * What the real SDK does without devices is kept: um_get_device_list finds nothing, and reading a device that does
 * not answer fails with LIBUM_TIMEOUT (-3, "Timeout") through um_last_error. Positions are micrometres (floats);
 * moves land at once (the wrapper's MoveRequest then sees the target reached), unless the device FOLLOWS: then a
 * move only sets its target and speed (stub_um_motion), something else moves it (stub_um_set_position: the
 * simulator, tests/stubs/sim_bridge.py) and the drive status is busy until the position reaches the target, as
 * a real uMp reports while it moves. A take_step while a move is in progress adds to that move's target: what
 * magvla's driver assumes (it accumulates its own target); whether the uMp firmware steps from its target or from
 * where it is when a step arrives mid-move is to be confirmed on a rig (docs/hardware.md, "What the drivers do").
 *
 * Test control: the stub_um_* functions (add devices, make one stop answering, read the command log). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAXDEV 32
#define MAXLOG 65536
enum { LIBUM_TIMEOUT = -3, LIBUM_INVALID_DEV = -5 };
enum { CMD_STEP = 1, CMD_GOTO = 2, CMD_STOP = 3, CMD_READ = 4 };

typedef struct {
    int id, axes, unreachable, follow, stops;
    float pos[4];
    double target[4], speed; /* the last move's target (um) and speed (um/s), in follow mode */
} Device;

typedef struct {
    int dev, kind;
    double v[10]; /* x y z w (or deltas), 4 speeds, mode, acceleration; for reads v[0] = timeout */
} Command;

typedef struct {
    char opaque[200000]; /* larger than the wrapper's um_state, which it maps onto this handle */
    int last_error;
} State;

#define SHM_ENV "MAGVLA_UM_SHM"
#define STUB_SHARE stub_um_share
#include "shared_table.h"
static Command *cmds = 0;
static int ncmd = 0;

static Device *find(int id) {
    for (int i = 0; i < ndev; i++)
        if (devs[i].id == id) return &devs[i];
    return 0;
}

static int fail(State *s, int code) {
    s->last_error = code;
    return code;
}

static void log_cmd(int dev, int kind, const double *v) {
    if (!cmds) cmds = calloc(MAXLOG, sizeof(Command));
    if (ncmd >= MAXLOG) return;
    cmds[ncmd].dev = dev;
    cmds[ncmd].kind = kind;
    memcpy(cmds[ncmd].v, v, sizeof(double) * 10);
    ncmd++;
}

/* -- the libum API ------------------------------------------------------------------------------------------ */
const char *um_get_version(void) { return "v1.504"; }

long long um_open(const char *address, unsigned int timeout, int group) {
    (void)address;
    (void)timeout;
    (void)group;
    return (long long)(size_t)calloc(1, sizeof(State));
}

int um_close(State *s) {
    free(s);
    return 0;
}

const char *um_errorstr(int err) {
    switch (err) {
    case 0: return "No error";
    case -2: return "Not opened";
    case LIBUM_TIMEOUT: return "Timeout";
    case -4: return "Illegal argument";
    case LIBUM_INVALID_DEV: return "Illegal device identity";
    default: return "Unknown error";
    }
}

int um_last_error(State *s) { return s->last_error; }
int um_last_os_errno(State *s) {
    (void)s;
    return 0;
}

int um_get_device_list(State *s, int *out, int max) {
    int n = 0;
    for (int i = 0; i < ndev && n < max; i++)
        if (!devs[i].unreachable) out[n++] = devs[i].id;
    (void)s;
    return n;
}

int um_get_axis_count(State *s, int dev) {
    Device *d = find(dev);
    return d ? d->axes : fail(s, LIBUM_INVALID_DEV);
}

int um_get_positions(State *s, int dev, int timeout, float *x, float *y, float *z, float *w, int *elapsed) {
    Device *d = find(dev);
    double v[10] = {timeout};
    log_cmd(dev, CMD_READ, v);
    if (!d || d->unreachable) return fail(s, LIBUM_TIMEOUT);
    *x = d->pos[0];
    *y = d->pos[1];
    *z = d->pos[2];
    *w = d->pos[3];
    *elapsed = 0;
    return 0;
}

int um_take_step(State *s, int dev, float dx, float dy, float dz, float dw, int sx, int sy, int sz, int sw, int mode,
                 int acceleration) {
    Device *d = find(dev);
    if (!d || d->unreachable) return fail(s, LIBUM_TIMEOUT);
    double v[10] = {dx, dy, dz, dw, sx, sy, sz, sw, mode, acceleration};
    log_cmd(dev, CMD_STEP, v);
    float step[4] = {dx, dy, dz, dw};
    if (d->follow) { /* a step adds to the move in progress (ASSUMED: magvla's driver relies on it; see below) */
        for (int k = 0; k < 4; k++) d->target[k] += step[k];
        d->speed = sqrt((double)sx * sx + (double)sy * sy + (double)sz * sz);
        return 0;
    }
    for (int k = 0; k < 4; k++) d->pos[k] += step[k];
    return 0;
}

int um_goto_position_ext(State *s, int dev, float x, float y, float z, float w, float sx, float sy, float sz, float sw,
                         int mode, int acceleration) {
    Device *d = find(dev);
    if (!d || d->unreachable) return fail(s, LIBUM_TIMEOUT);
    float target[4] = {x, y, z, w};
    double v[10] = {x, y, z, w, sx, sy, sz, sw, mode, acceleration};
    log_cmd(dev, CMD_GOTO, v);
    if (d->follow) {
        double s2 = 0;
        float speeds[3] = {sx, sy, sz};
        for (int k = 0; k < 4; k++) d->target[k] = isnan(target[k]) ? d->pos[k] : target[k];
        for (int k = 0; k < 3; k++)
            if (!isnan(speeds[k])) s2 += (double)speeds[k] * speeds[k];
        d->speed = sqrt(s2);
        return 0;
    }
    for (int k = 0; k < 4; k++)
        if (!isnan(target[k])) d->pos[k] = target[k];
    return 0;
}

int um_stop(State *s, int dev) {
    Device *d = find(dev);
    if (!d || d->unreachable) return fail(s, LIBUM_TIMEOUT);
    double v[10] = {0};
    log_cmd(dev, CMD_STOP, v);
    if (d->follow) {
        for (int k = 0; k < 4; k++) d->target[k] = d->pos[k];
        d->stops++;
    }
    return 0;
}

int um_receive(State *s, int timeout) {
    (void)s;
    (void)timeout;
    return 0;
}

int um_get_drive_status(State *s, int dev) {
    Device *d = find(dev);
    if (!d || d->unreachable) return fail(s, LIBUM_TIMEOUT);
    if (d->follow)
        for (int k = 0; k < d->axes && k < 4; k++)
            if (fabs(d->pos[k] - d->target[k]) > 0.5) return 1; /* busy: moving */
    return 0; /* idle */
}

int um_ping(State *s, int dev) {
    Device *d = find(dev);
    return (!d || d->unreachable) ? fail(s, LIBUM_TIMEOUT) : 0;
}

/* -- test control ---------------------------------------------------------------------------------------------- */
void stub_um_reset(void) {
    ndev = 0;
    ncmd = 0;
}

int stub_um_add_device(int id, float x, float y, float z, int axes) {
    if (ndev >= MAXDEV) return -1;
    devs[ndev].id = id;
    devs[ndev].axes = axes;
    devs[ndev].unreachable = 0;
    devs[ndev].follow = 0;
    devs[ndev].stops = 0;
    devs[ndev].pos[0] = x;
    devs[ndev].pos[1] = y;
    devs[ndev].pos[2] = z;
    devs[ndev].pos[3] = 0;
    return ndev++;
}

void stub_um_set_unreachable(int id, int unreachable) {
    Device *d = find(id);
    if (d) d->unreachable = unreachable;
}

void stub_um_position(int id, double *out) {
    Device *d = find(id);
    for (int k = 0; k < 4; k++) out[k] = d ? d->pos[k] : NAN;
}

/* follow mode: moves set the target; the position comes from stub_um_set_position */
void stub_um_set_follow(int id, int follow) {
    Device *d = find(id);
    if (!d) return;
    d->follow = follow;
    for (int k = 0; k < 4; k++) d->target[k] = d->pos[k];
}

void stub_um_set_position(int id, double x, double y, double z) {
    Device *d = find(id);
    if (!d) return;
    d->pos[0] = (float)x;
    d->pos[1] = (float)y;
    d->pos[2] = (float)z;
}

/* the last move: target x y z w (um), speed (um/s), stops so far */
void stub_um_motion(int id, double *out) {
    Device *d = find(id);
    for (int k = 0; k < 6; k++) out[k] = NAN;
    if (!d) return;
    for (int k = 0; k < 4; k++) out[k] = d->target[k];
    out[4] = d->speed;
    out[5] = d->stops;
}

int stub_um_command_count(void) { return ncmd; }

int stub_um_command(int i, int *dev, double *values) {
    if (i < 0 || i >= ncmd) return -1;
    *dev = cmds[i].dev;
    memcpy(values, cmds[i].v, sizeof(double) * 10);
    return cmds[i].kind;
}
