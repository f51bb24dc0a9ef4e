/* A stand-in for OpenHaptics' libHD.so: the C functions that pyOpenHaptics 1.0.1 (and magvla's Touch driver)
 * call, over simulated Touch devices, so that CI runs the real Python wrapper line for line.
 *
 * Semantics kept from OpenHaptics: hdInitDevice returns HD_INVALID_HANDLE for an unknown name and makes a new
 * device current; state queries (hdGet*, hdSet*) act on the CURRENT device and only inside its frame
 * (hdBeginFrame / hdEndFrame), else the call fails with an error on the error stack (hdGetError pops it); forces
 * are rendered at hdEndFrame only where HD_FORCE_OUTPUT is enabled; ONE scheduler thread calls every
 * asynchronous callback at the servo rate until it returns HD_CALLBACK_DONE.
 *
 * Test control: the stub_* functions (add devices, move them, press buttons, make one fail, read the forces). */
#include <math.h>
#include <pthread.h>
#include <string.h>
#include <time.h>

typedef unsigned int HDenum, HHD, HDerror, HDCallbackCode;
typedef unsigned long HDSchedulerHandle;
typedef HDCallbackCode (*HDSchedulerCallback)(void *);
typedef struct {
    HDerror errorCode;
    int internalErrorCode;
    HHD hHD;
} HDErrorInfo;

enum {
    HD_SUCCESS = 0x000,
    HD_INVALID_ENUM = 0x0100,
    HD_INVALID_VALUE = 0x0101,
    HD_INVALID_OPERATION = 0x0103,
    HD_DEVICE_FAULT = 0x0300,
    HD_COMM_ERROR = 0x0302,
    HD_ILLEGAL_BEGIN = 0x0400,
    HD_ILLEGAL_END = 0x0401,
    HD_CURRENT_BUTTONS = 0x2000,
    HD_CURRENT_TRANSFORM = 0x2052,
    HD_DEVICE_MODEL_TYPE = 0x2501,
    HD_DEVICE_VENDOR = 0x2503,
    HD_CURRENT_FORCE = 0x2700,
    HD_FORCE_OUTPUT = 0x4000,
};
#define HD_INVALID_HANDLE 0xFFFFFFFFu
#define MAXDEV 4
#define MAXCB 16
#define MAXERR 64

typedef struct {
    char name[64];
    int open, in_frame, force_enabled, failing;
    double position[3];
    int buttons;
    double force[3];          /* set in the current frame */
    double rendered_force[3]; /* what the motors got at the last hdEndFrame */
    unsigned long frames;
} Device;

#define SHM_ENV "MAGVLA_HD_SHM"
#define STUB_SHARE stub_share
#include "shared_table.h"
static int current = -1;
static HDErrorInfo errors[MAXERR];
static int nerr = 0;
static struct {
    HDSchedulerCallback cb;
    void *data;
    int active;
} cbs[MAXCB];
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static pthread_t thread;
static volatile int running = 0;
static int rate_hz = 1000;
static unsigned long ticks = 0;

static void push_error(HDerror code, int dev) {
    pthread_mutex_lock(&mu);
    if (nerr < MAXERR) {
        errors[nerr].errorCode = code;
        errors[nerr].internalErrorCode = 0;
        errors[nerr].hHD = dev < 0 ? HD_INVALID_HANDLE : (HHD)(dev + 1);
        nerr++;
    }
    pthread_mutex_unlock(&mu);
}

static int index_of(HHD h) {
    int i = (int)h - 1;
    return (i >= 0 && i < ndev && devs[i].open) ? i : -1;
}

/* the current device, inside its frame; else an error */
static Device *framed(void) {
    if (current < 0 || !devs[current].open) {
        push_error(HD_INVALID_OPERATION, current);
        return 0;
    }
    if (!devs[current].in_frame) {
        push_error(HD_ILLEGAL_BEGIN, current);
        return 0;
    }
    return &devs[current];
}

/* -- the OpenHaptics HD API ---------------------------------------------------------------------------------- */
HHD hdInitDevice(const char *name) {
    for (int i = 0; i < ndev; i++) {
        if (strcmp(devs[i].name, name) == 0 && !devs[i].failing) {
            devs[i].open = 1;
            current = i;
            return (HHD)(i + 1);
        }
    }
    push_error(HD_DEVICE_FAULT, -1);
    return HD_INVALID_HANDLE;
}

void hdDisableDevice(HHD h) {
    int i = index_of(h);
    if (i < 0) {
        push_error(HD_INVALID_VALUE, -1);
        return;
    }
    devs[i].open = 0;
    devs[i].in_frame = 0;
    if (current == i) current = -1;
}

void hdMakeCurrentDevice(HHD h) {
    int i = index_of(h);
    if (i < 0) {
        push_error(HD_INVALID_VALUE, -1);
        return;
    }
    current = i;
}

HHD hdGetCurrentDevice(void) { return current < 0 ? HD_INVALID_HANDLE : (HHD)(current + 1); }

void hdBeginFrame(HHD h) {
    int i = index_of(h);
    if (i < 0) {
        push_error(HD_INVALID_VALUE, -1);
        return;
    }
    if (devs[i].failing) {
        push_error(HD_COMM_ERROR, i);
        return;
    }
    if (devs[i].in_frame) {
        push_error(HD_ILLEGAL_BEGIN, i);
        return;
    }
    devs[i].in_frame = 1;
    devs[i].force[0] = devs[i].force[1] = devs[i].force[2] = 0.0;
}

void hdEndFrame(HHD h) {
    int i = index_of(h);
    if (i < 0) {
        push_error(HD_INVALID_VALUE, -1);
        return;
    }
    if (!devs[i].in_frame) {
        push_error(HD_ILLEGAL_END, i);
        return;
    }
    for (int k = 0; k < 3; k++) devs[i].rendered_force[k] = devs[i].force_enabled ? devs[i].force[k] : 0.0;
    devs[i].in_frame = 0;
    devs[i].frames++;
}

void hdGetDoublev(HDenum code, double *out) {
    Device *d = framed();
    if (!d) return;
    if (code == HD_CURRENT_TRANSFORM) {
        for (int k = 0; k < 16; k++) out[k] = (k % 5 == 0) ? 1.0 : 0.0; /* identity rotation */
        out[12] = d->position[0];                                        /* T[3][0..2]: translation, mm */
        out[13] = d->position[1];
        out[14] = d->position[2];
    } else if (code == HD_CURRENT_FORCE) {
        for (int k = 0; k < 3; k++) out[k] = d->force[k];
    } else {
        push_error(HD_INVALID_ENUM, current);
    }
}

void hdGetIntegerv(HDenum code, int *out) {
    Device *d = framed();
    if (!d) return;
    if (code == HD_CURRENT_BUTTONS)
        *out = d->buttons;
    else
        push_error(HD_INVALID_ENUM, current);
}

void hdSetDoublev(HDenum code, const double *value) {
    Device *d = framed();
    if (!d) return;
    if (code != HD_CURRENT_FORCE) {
        push_error(HD_INVALID_ENUM, current);
        return;
    }
    for (int k = 0; k < 3; k++) d->force[k] = value[k];
}

HDErrorInfo hdGetError(void) {
    HDErrorInfo e = {HD_SUCCESS, 0, HD_INVALID_HANDLE};
    pthread_mutex_lock(&mu);
    if (nerr > 0) {
        e = errors[0];
        memmove(errors, errors + 1, sizeof(HDErrorInfo) * (size_t)(nerr - 1));
        nerr--;
    }
    pthread_mutex_unlock(&mu);
    return e;
}

void hdEnable(HDenum cap) {
    if (current < 0) {
        push_error(HD_INVALID_OPERATION, -1);
        return;
    }
    if (cap == HD_FORCE_OUTPUT) devs[current].force_enabled = 1;
}

void hdDisable(HDenum cap) {
    if (current >= 0 && cap == HD_FORCE_OUTPUT) devs[current].force_enabled = 0;
}

const char *hdGetString(HDenum code) {
    if (code == HD_DEVICE_MODEL_TYPE) return "Touch (stand-in)";
    if (code == HD_DEVICE_VENDOR) return "3D Systems (stand-in)";
    return "";
}

static void *servo(void *arg) {
    (void)arg;
    struct timespec period = {0, 1000000000L / rate_hz};
    while (running) {
        HDSchedulerCallback todo[MAXCB];
        void *data[MAXCB];
        int idx[MAXCB], n = 0;
        pthread_mutex_lock(&mu);
        for (int i = 0; i < MAXCB; i++)
            if (cbs[i].active) {
                todo[n] = cbs[i].cb;
                data[n] = cbs[i].data;
                idx[n++] = i;
            }
        pthread_mutex_unlock(&mu);
        for (int k = 0; k < n && running; k++)
            if (todo[k](data[k]) == 0) { /* HD_CALLBACK_DONE */
                pthread_mutex_lock(&mu);
                cbs[idx[k]].active = 0;
                pthread_mutex_unlock(&mu);
            }
        ticks++;
        nanosleep(&period, 0);
    }
    return 0;
}

void hdStartScheduler(void) {
    if (running) return;
    running = 1;
    pthread_create(&thread, 0, servo, 0);
}

void hdStopScheduler(void) {
    if (!running) return;
    running = 0;
    if (!pthread_equal(pthread_self(), thread)) pthread_join(thread, 0);
}

HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *data, unsigned short priority) {
    (void)priority;
    pthread_mutex_lock(&mu);
    for (int i = 0; i < MAXCB; i++)
        if (!cbs[i].active) {
            cbs[i].cb = cb;
            cbs[i].data = data;
            cbs[i].active = 1;
            pthread_mutex_unlock(&mu);
            return (HDSchedulerHandle)(i + 1);
        }
    pthread_mutex_unlock(&mu);
    push_error(HD_INVALID_OPERATION, -1);
    return 0;
}

void hdScheduleSynchronous(HDSchedulerCallback cb, void *data, unsigned short priority) {
    (void)priority;
    cb(data);
}

void hdUnschedule(HDSchedulerHandle handle) {
    pthread_mutex_lock(&mu);
    if (handle >= 1 && handle <= MAXCB) cbs[handle - 1].active = 0;
    pthread_mutex_unlock(&mu);
}

/* -- test control ---------------------------------------------------------------------------------------------- */
void stub_reset(void) {
    hdStopScheduler();
    pthread_mutex_lock(&mu);
    memset(devs, 0, sizeof devs);
    memset(cbs, 0, sizeof cbs);
    ndev = 0;
    nerr = 0;
    current = -1;
    ticks = 0;
    pthread_mutex_unlock(&mu);
}

int stub_add_device(const char *name) {
    if (ndev >= MAXDEV) return -1;
    strncpy(devs[ndev].name, name, sizeof devs[ndev].name - 1);
    return ndev++;
}

void stub_set_state(int i, double x, double y, double z, int buttons) {
    devs[i].position[0] = x;
    devs[i].position[1] = y;
    devs[i].position[2] = z;
    devs[i].buttons = buttons;
}

void stub_set_failing(int i, int failing) { devs[i].failing = failing; }
void stub_rendered_force(int i, double *out) { memcpy(out, devs[i].rendered_force, sizeof(double) * 3); }
int stub_force_enabled(int i) { return devs[i].force_enabled; }
int stub_is_open(int i) { return devs[i].open; }
unsigned long stub_frames(int i) { return devs[i].frames; }
int stub_scheduler_running(void) { return running; }
int stub_callbacks(void) {
    int n = 0;
    for (int i = 0; i < MAXCB; i++) n += cbs[i].active;
    return n;
}
int stub_pending_errors(void) { return nerr; }
