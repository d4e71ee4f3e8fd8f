/*
 * A minimal C host for benchmarks/fmi_call_cost.py and tests/test_shim.py: loads one extracted
 * co-simulation FMU, instantiates and initializes it on the main thread, then, on a second thread
 * (as libcosim's workers do), times N fmi2GetReal calls and N fmi2DoStep calls, and looks whether
 * that thread still has a Python thread state after them. Then 50 short-lived threads make one
 * fmi2GetReal each, and the Python thread states left are counted. Prints one line:
 *     getReal_ns=<median of R rounds> doStep_ns=<...> calls=<2*N*R> kept_thread_state=<0|1>
 *     thread_states=<left after the 50 threads>
 * Run it with libpython preloaded (the FMUs embed Python), e.g. under strace -f -c to count
 * system calls per FMI call.
 *
 *     fmi_call_host DIR MODEL_IDENTIFIER GUID VR_REAL N R
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *C;
typedef int S; /* fmi2Status */
typedef struct {
    void (*logger)(void *, const char *, S, const char *, const char *, ...);
    void *(*alloc)(size_t, size_t);
    void (*free)(void *);
    void (*step_finished)(void *, S);
    void *env;
} Callbacks;

static void logger(void *env, const char *name, S status, const char *category, const char *message, ...)
{
    if (status < 3) return;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%d] %s: ", status, name);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static C (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int);
static S (*setup)(C, int, double, double, int, double);
static S (*enter_init)(C), (*exit_init)(C), (*terminate)(C);
static void (*free_instance)(C);
static S (*get_real)(C, const unsigned *, size_t, double *);
static S (*do_step)(C, double, double, int);

static C component;
static unsigned vr;
static long n, rounds;
static double get_ns, step_ns;
static int kept_thread_state;
static void *(*this_thread_state)(void); /* the Python C API, from the preloaded libpython */

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void *worker(void *arg)
{
    double *g = calloc(rounds, sizeof(double)), *d = calloc(rounds, sizeof(double)), value, t = 0.0;
    for (long r = 0; r < rounds; r++) {
        double t0 = now();
        for (long i = 0; i < n; i++) {
            if (get_real(component, &vr, 1, &value) > 1) { fprintf(stderr, "getReal failed\n"); exit(2); }
        }
        double t1 = now();
        for (long i = 0; i < n; i++, t += 1e-3) {
            if (do_step(component, t, 1e-3, 1) > 1) { fprintf(stderr, "doStep failed\n"); exit(2); }
        }
        double t2 = now();
        g[r] = n ? (t1 - t0) / n : 0;
        d[r] = n ? (t2 - t1) / n : 0;
    }
    qsort(g, rounds, sizeof(double), by_value);
    qsort(d, rounds, sizeof(double), by_value);
    get_ns = g[rounds / 2];
    step_ns = d[rounds / 2];
    free(g);
    free(d);
    kept_thread_state = this_thread_state() != NULL;
    return NULL;
}

static void *one_call(void *arg)
{
    double value;
    get_real(component, &vr, 1, &value);
    return NULL;
}

static int count_thread_states(void)
{
    int (*ensure)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "PyGILState_Release");
    void *(*interpreter)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyInterpreterState_Main");
    void *(*head)(void *) = (void *(*)(void *))dlsym(RTLD_DEFAULT, "PyInterpreterState_ThreadHead");
    void *(*next)(void *) = (void *(*)(void *))dlsym(RTLD_DEFAULT, "PyThreadState_Next");
    int count = 0, gil = ensure();
    for (void *t = head(interpreter()); t != NULL; t = next(t)) count++;
    release(gil);
    return count;
}

int main(int argc, char **argv)
{
    if (argc != 7) {
        fprintf(stderr, "usage: %s DIR MODEL_IDENTIFIER GUID VR_REAL N ROUNDS\n", argv[0]);
        return 1;
    }
    char path[4096], resources[4096];
    snprintf(path, sizeof(path), "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(resources, sizeof(resources), "file://%s/resources", argv[1]);
    vr = (unsigned)strtoul(argv[4], NULL, 10);
    n = strtol(argv[5], NULL, 10);
    rounds = strtol(argv[6], NULL, 10);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "%s\n", dlerror());
        return 1;
    }
#define LOAD(var, name) *(void **)&var = dlsym(lib, name)
    LOAD(instantiate, "fmi2Instantiate");
    LOAD(setup, "fmi2SetupExperiment");
    LOAD(enter_init, "fmi2EnterInitializationMode");
    LOAD(exit_init, "fmi2ExitInitializationMode");
    LOAD(terminate, "fmi2Terminate");
    LOAD(free_instance, "fmi2FreeInstance");
    LOAD(get_real, "fmi2GetReal");
    LOAD(do_step, "fmi2DoStep");
    *(void **)&this_thread_state = dlsym(RTLD_DEFAULT, "PyGILState_GetThisThreadState");
    if (this_thread_state == NULL) {
        fprintf(stderr, "no Python C API: preload libpython\n");
        return 1;
    }
    Callbacks cb = {logger, calloc, free, NULL, NULL};
    component = instantiate("bench", 1, argv[3], resources, &cb, 0, 0);
    if (component == NULL || setup(component, 0, 0.0, 0.0, 0, 0.0) > 1 || enter_init(component) > 1 ||
        exit_init(component) > 1) {
        fprintf(stderr, "initialization failed\n");
        return 1;
    }
    pthread_t thread;
    pthread_create(&thread, NULL, worker, NULL);
    pthread_join(thread, NULL);
    for (int i = 0; i < 50; i++) {
        pthread_create(&thread, NULL, one_call, NULL);
        pthread_join(thread, NULL);
    }
    int thread_states = count_thread_states();
    terminate(component);
    free_instance(component);
    dlclose(lib);
    printf("getReal_ns=%.0f doStep_ns=%.0f calls=%ld kept_thread_state=%d thread_states=%d\n", get_ns, step_ns,
           2 * n * rounds, kept_thread_state, thread_states);
    return 0;
}
