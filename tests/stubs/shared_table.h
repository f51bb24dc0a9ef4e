/* The device table of a stand-in, in this process or (its SHM_ENV environment variable names a file) in a file
 * mapped by every process that loads the stand-in: a test process and a magvla process it starts then share the
 * devices (tests/stubs/__init__.py, share_with_children). Include after defining Device, MAXDEV, SHM_ENV and
 * STUB_SHARE (the name of the test-control function that switches the table). */
#include <fcntl.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <unistd.h>

typedef struct {
    int ndev;
    Device devs[MAXDEV];
} Table;

static Table local_table, *shared_table = 0;

static Table *map_table(const char *path) {
    Table *t = 0;
    int fd = open(path, O_RDWR | O_CREAT, 0600);
    if (fd >= 0 && ftruncate(fd, sizeof(Table)) == 0) {
        void *m = mmap(0, sizeof(Table), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
        if (m != MAP_FAILED) t = (Table *)m;
    }
    if (fd >= 0) close(fd);
    return t;
}

static Table *table(void) {
    if (!shared_table) {
        const char *path = getenv(SHM_ENV);
        shared_table = (path && *path) ? map_table(path) : 0;
        if (!shared_table) shared_table = &local_table;
    }
    return shared_table;
}

/* test control: share the device table through the file at path from now on (NULL: this process's own again) */
void STUB_SHARE(const char *path) {
    Table *t = path ? map_table(path) : &local_table;
    if (t) shared_table = t;
}

#define devs (table()->devs)
#define ndev (table()->ndev)
