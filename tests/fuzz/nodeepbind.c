/* LD_PRELOAD shim for the sanitizer run of the Python tests: CasADi loads its plugins with
 * RTLD_DEEPBIND, which the sanitizer runtime refuses; this drops the flag. */
#define _GNU_SOURCE
#include <dlfcn.h>

void *dlopen(const char *file, int mode) {
    static void *(*next)(const char *, int);
    if (!next) next = (void *(*)(const char *, int))dlsym(RTLD_NEXT, "dlopen");
    return next(file, mode & ~RTLD_DEEPBIND);
}
