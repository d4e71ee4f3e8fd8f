/*
 * A small FMI 2.0 Co-Simulation host of the project's own, for the tests (tests/test_runtime.py):
 * it loads extracted FMUs as any C host does (no Python in its process, nothing preloaded) and
 * runs a little script of FMI calls given on its command line, printing what each returned.
 * Built with gcc for Linux and with MinGW-w64 for Windows (run under Wine).
 *
 *     fmu_host [--parallel] [--no-logger] [--fmu DIR MODEL GUID NAME] ... COMMAND ...
 *
 * Each --fmu loads and instantiates one FMU (extracted into DIR) as instance NAME; the commands
 * then apply to the last one loaded unless prefixed with "@NAME:". With --parallel (Linux) the
 * FMUs are instantiated at once, each from its own thread; with --no-logger the callbacks hold no
 * logger (FMI asks for one; some hosts pass none). Commands:
 *     init                 fmi2SetupExperiment(t0 = 0) and fmi2EnterInitializationMode
 *     exit                 fmi2ExitInitializationMode
 *     real:VR=VALUE        fmi2SetReal (VALUE may be nan, inf, -inf)
 *     get:VR               fmi2GetReal
 *     dostep:T:H           one fmi2DoStep
 *     run:H:N:VR,VR,...    N fmi2DoSteps of H from t = 0 (after init/exit), each step's outputs
 *                          printed as "row NAME t v1 v2 ..." with %.17g
 *     simulate:H:N:VR,...  the same on fmpy.simulate_fmu's grid: step n from n*H, of (n+1)*H - n*H
 *     state                fmi2GetFMUstate, serialize, deserialize, fmi2SetFMUstate twice, free both;
 *                          prints the worst status and the serialized size
 *     free                 fmi2Terminate (if initialized) and fmi2FreeInstance
 *     pythons              the number of CPython libraries mapped in the process
 *     libpythons           their paths (Windows: their module names), separated by spaces
 *     threads:VR:N:R       (Linux) on a second thread with no Python thread state, as libcosim's
 *                          workers, R rounds of N fmi2GetReal(VR) and N fmi2DoStep(h = 1 ms);
 *                          then 50 short-lived threads make one fmi2GetReal each. Prints the
 *                          median ns per call, whether the second thread kept a Python thread
 *                          state after its calls, and the thread states left after the 50
 * Every command prints "NAME COMMAND -> STATUS [value]"; the logger prints "log NAME STATUS message".
 * Exit code: 0, or 2 when an FMU could not be loaded or instantiated.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
#include <psapi.h>
#define LIB_SUFFIX ".dll"
#define PLATFORM "win64"
#else
#include <dlfcn.h>
#include <pthread.h>
#include <time.h>
#define LIB_SUFFIX ".so"
#define PLATFORM "linux64"
#endif

typedef void *C;
typedef int S;
typedef struct {
    void (*logger)(void *, const char *, S, const char *, const char *, ...);
    void *(*alloc)(size_t, size_t);
    void (*free)(void *);
    void (*step_finished)(void *, S);
    void *env;
} Callbacks;

typedef struct {
    char name[64];
    void *lib;
    C c;
    int initialized;
    C (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int);
    S (*setup)(C, int, double, double, int, double);
    S (*enter_init)(C), (*exit_init)(C), (*terminate)(C);
    void (*free_instance)(C);
    S (*set_real)(C, const unsigned *, size_t, const double *);
    S (*get_real)(C, const unsigned *, size_t, double *);
    S (*do_step)(C, double, double, int);
    S (*get_state)(C, void **), (*set_state)(C, void *), (*free_state)(C, void **);
    S (*state_size)(C, void *, size_t *), (*serialize)(C, void *, char *, size_t);
    S (*deserialize)(C, const char *, size_t, void **);
} Fmu;

static void logger(void *env, const char *name, S status, const char *category, const char *message, ...)
{
    va_list args;
    va_start(args, message);
    printf("log %s %d ", name ? name : "?", status);
    vprintf(message, args);
    printf("\n");
    fflush(stdout);
    va_end(args);
}

static void *calloc_(size_t n, size_t size) { return calloc(n, size); }

static Callbacks callbacks = {logger, calloc_, free, NULL, NULL};

static void *load(const char *path)
{
#ifdef _WIN32
    wchar_t w[4096];
    MultiByteToWideChar(CP_UTF8, 0, path, -1, w, 4096);
    return LoadLibraryExW(w, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
#else
    return dlopen(path, RTLD_NOW | RTLD_LOCAL);
#endif
}

static void *symbol(void *lib, const char *name)
{
#ifdef _WIN32
    return (void *)GetProcAddress((HMODULE)lib, name);
#else
    return dlsym(lib, name);
#endif
}

static int pythons(char *names, size_t size)
{
    int count = 0;
    size_t used = 0;
    names[0] = 0;
#ifdef _WIN32
    HMODULE modules[1024];
    DWORD needed;
    if (EnumProcessModules(GetCurrentProcess(), modules, sizeof(modules), &needed)) {
        for (DWORD i = 0; i < needed / sizeof(HMODULE); i++) {
            char name[MAX_PATH];
            if (GetModuleBaseNameA(GetCurrentProcess(), modules[i], name, MAX_PATH) &&
                _strnicmp(name, "python3", 7) == 0 && _stricmp(name, "python3.dll") != 0) {
                count++;
                used += (size_t)snprintf(names + used, used < size ? size - used : 0, "%s%s", used ? " " : "", name);
            }
        }
    }
#else
    FILE *maps = fopen("/proc/self/maps", "r");
    char line[4096], seen[16][1024];
    int n_seen = 0;
    while (maps && fgets(line, sizeof(line), maps)) {
        char *path = strchr(line, '/');
        if (!path || !strstr(path, "libpython3")) continue;
        path[strcspn(path, "\n")] = 0;
        int known = 0;
        for (int i = 0; i < n_seen; i++) known |= strcmp(seen[i], path) == 0;
        if (!known && n_seen < 16) snprintf(seen[n_seen++], sizeof(seen[0]), "%s", path);
    }
    if (maps) fclose(maps);
    count = n_seen;
    for (int i = 0; i < n_seen; i++)
        used += (size_t)snprintf(names + used, used < size ? size - used : 0, "%s%s", used ? " " : "", seen[i]);
#endif
    return count;
}

#ifndef _WIN32
typedef struct {
    Fmu *f;
    const char *guid, *uri;
} Job;

static void *instantiate_job(void *arg)
{
    Job *job = (Job *)arg;
    job->f->c = job->f->instantiate(job->f->name, 1 /* fmi2CoSimulation */, job->guid, job->uri, &callbacks, 0, 0);
    return NULL;
}
#endif

static int open_fmu(Fmu *f, const char *dir, const char *model, const char *guid, const char *name, int defer,
                    char *uri_out)
{
    char path[4096], uri[4200];
#ifdef _WIN32
    snprintf(path, sizeof(path), "%s\\binaries\\" PLATFORM "\\%s" LIB_SUFFIX, dir, model);
    snprintf(uri, sizeof(uri), "file:///%s/resources", dir);
#else
    snprintf(path, sizeof(path), "%s/binaries/" PLATFORM "/%s" LIB_SUFFIX, dir, model);
    snprintf(uri, sizeof(uri), "file://%s/resources", dir);
#endif
    snprintf(f->name, sizeof(f->name), "%s", name);
    f->lib = load(path);
    if (f->lib == NULL) {
        printf("%s load -> cannot load %s\n", name, path);
        return -1;
    }
#define GET(field, fname) *(void **)&f->field = symbol(f->lib, fname)
    GET(instantiate, "fmi2Instantiate");
    GET(setup, "fmi2SetupExperiment");
    GET(enter_init, "fmi2EnterInitializationMode");
    GET(exit_init, "fmi2ExitInitializationMode");
    GET(terminate, "fmi2Terminate");
    GET(free_instance, "fmi2FreeInstance");
    GET(set_real, "fmi2SetReal");
    GET(get_real, "fmi2GetReal");
    GET(do_step, "fmi2DoStep");
    GET(get_state, "fmi2GetFMUstate");
    GET(set_state, "fmi2SetFMUstate");
    GET(free_state, "fmi2FreeFMUstate");
    GET(state_size, "fmi2SerializedFMUstateSize");
    GET(serialize, "fmi2SerializeFMUstate");
    GET(deserialize, "fmi2DeSerializeFMUstate");
#undef GET
    if (defer) {
        snprintf(uri_out, 4200, "%s", uri);
        return 0;
    }
    f->c = f->instantiate(name, 1 /* fmi2CoSimulation */, guid, uri, &callbacks, 0, 0);
    printf("%s instantiate -> %s\n", name, f->c ? "ok" : "NULL");
    fflush(stdout);
    return f->c ? 0 : -1;
}

#ifndef _WIN32
/* ------------------------------------------------------------------ threads: the shim's kept thread states */
typedef struct {
    Fmu *f;
    unsigned vr;
    long n, rounds;
    double get_ns, step_ns;
    int kept;
} Probe;

static double now_ns(void)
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

static void *probe_thread(void *arg)
{
    Probe *p = (Probe *)arg;
    double *g = calloc(p->rounds, sizeof(double)), *d = calloc(p->rounds, sizeof(double)), value, t = 0.0;
    for (long r = 0; r < p->rounds; r++) {
        double t0 = now_ns();
        for (long i = 0; i < p->n; i++) p->f->get_real(p->f->c, &p->vr, 1, &value);
        double t1 = now_ns();
        for (long i = 0; i < p->n; i++, t += 1e-3) p->f->do_step(p->f->c, t, 1e-3, 1);
        double t2 = now_ns();
        g[r] = p->n ? (t1 - t0) / p->n : 0;
        d[r] = p->n ? (t2 - t1) / p->n : 0;
    }
    qsort(g, p->rounds, sizeof(double), by_value);
    qsort(d, p->rounds, sizeof(double), by_value);
    p->get_ns = g[p->rounds / 2];
    p->step_ns = d[p->rounds / 2];
    free(g);
    free(d);
    void *(*this_thread_state)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyGILState_GetThisThreadState");
    p->kept = this_thread_state != NULL && this_thread_state() != NULL;
    return NULL;
}

static void *one_call(void *arg)
{
    Probe *p = (Probe *)arg;
    double value;
    p->f->get_real(p->f->c, &p->vr, 1, &value);
    return NULL;
}

static int count_thread_states(void)
{
    int (*ensure)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "PyGILState_Release");
    void *(*interpreter)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyInterpreterState_Main");
    void *(*head)(void *) = (void *(*)(void *))dlsym(RTLD_DEFAULT, "PyInterpreterState_ThreadHead");
    void *(*next)(void *) = (void *(*)(void *))dlsym(RTLD_DEFAULT, "PyThreadState_Next");
    if (!ensure || !release || !interpreter || !head || !next) return -1;
    int count = 0, gil = ensure();
    for (void *t = head(interpreter()); t != NULL; t = next(t)) count++;
    release(gil);
    return count;
}

static void threads(Fmu *f, const char *spec)
{
    Probe p = {f, 0, 0, 1, 0.0, 0.0, 0};
    char *rest;
    p.vr = (unsigned)strtoul(spec, &rest, 10);
    p.n = strtol(rest + 1, &rest, 10);
    p.rounds = strtol(rest + 1, NULL, 10);
    pthread_t thread;
    pthread_create(&thread, NULL, probe_thread, &p);
    pthread_join(thread, NULL);
    for (int i = 0; i < 50; i++) {
        pthread_create(&thread, NULL, one_call, &p);
        pthread_join(thread, NULL);
    }
    printf("%s threads -> getReal_ns=%.0f doStep_ns=%.0f calls=%ld kept_thread_state=%d thread_states=%d\n", f->name,
           p.get_ns, p.step_ns, 2 * p.n * p.rounds, p.kept, count_thread_states());
}
#endif

static double number(const char *text)
{
    if (strcmp(text, "nan") == 0) return NAN;
    if (strcmp(text, "inf") == 0) return INFINITY;
    if (strcmp(text, "-inf") == 0) return -INFINITY;
    return strtod(text, NULL);
}

int main(int argc, char **argv)
{
    static Fmu fmus[16];
    static char uris[16][4200];
    const char *guids[16];
    int n = 0, i = 1, parallel = 0;
    setvbuf(stdout, NULL, _IOLBF, 0);
    if (i < argc && strcmp(argv[i], "--parallel") == 0) parallel = 1, i++;
    if (i < argc && strcmp(argv[i], "--no-logger") == 0) callbacks.logger = NULL, i++;
    while (i + 4 < argc + 1 && strcmp(argv[i], "--fmu") == 0 && n < 16) {
        guids[n] = argv[i + 3];
        if (open_fmu(&fmus[n], argv[i + 1], argv[i + 2], argv[i + 3], argv[i + 4], parallel, uris[n]) != 0) return 2;
        n++;
        i += 5;
    }
#ifdef _WIN32
    (void)guids;
#else
    if (parallel) {
        pthread_t threads[16];
        Job jobs[16];
        for (int k = 0; k < n; k++) {
            jobs[k] = (Job){&fmus[k], guids[k], uris[k]};
            pthread_create(&threads[k], NULL, instantiate_job, &jobs[k]);
        }
        int failed = 0;
        for (int k = 0; k < n; k++) {
            pthread_join(threads[k], NULL);
            printf("%s instantiate -> %s\n", fmus[k].name, fmus[k].c ? "ok" : "NULL");
            failed |= fmus[k].c == NULL;
        }
        if (failed) return 2;
    }
#endif
    for (; i < argc; i++) {
        char *cmd = argv[i];
        Fmu *f = n ? &fmus[n - 1] : NULL;
        if (cmd[0] == '@') {
            char *colon = strchr(cmd, ':');
            if (!colon) continue;
            *colon = 0;
            for (int k = 0; k < n; k++)
                if (strcmp(fmus[k].name, cmd + 1) == 0) f = &fmus[k];
            cmd = colon + 1;
        }
        if (strcmp(cmd, "pythons") == 0 || strcmp(cmd, "libpythons") == 0) {
            static char names[16 * 1024];
            int count = pythons(names, sizeof(names));
            if (strcmp(cmd, "pythons") == 0)
                printf("process pythons -> %d\n", count);
            else
                printf("process libpythons -> %s\n", names);
            continue;
        }
        if (f == NULL) continue;
        if (strcmp(cmd, "init") == 0) {
            S s = f->setup(f->c, 0, 0.0, 0.0, 0, 0.0);
            printf("%s setup -> %d\n", f->name, s);
            printf("%s enter -> %d\n", f->name, f->enter_init(f->c));
        } else if (strcmp(cmd, "exit") == 0) {
            S s = f->exit_init(f->c);
            f->initialized = 1;
            printf("%s exit -> %d\n", f->name, s);
        } else if (strncmp(cmd, "real:", 5) == 0) {
            unsigned vr = (unsigned)strtoul(cmd + 5, NULL, 10);
            double v = number(strchr(cmd, '=') + 1);
            printf("%s %s -> %d\n", f->name, cmd, f->set_real(f->c, &vr, 1, &v));
        } else if (strncmp(cmd, "get:", 4) == 0) {
            unsigned vr = (unsigned)strtoul(cmd + 4, NULL, 10);
            double v = 0.0;
            S s = f->get_real(f->c, &vr, 1, &v);
            printf("%s %s -> %d %.17g\n", f->name, cmd, s, v);
        } else if (strncmp(cmd, "dostep:", 7) == 0) {
            double t = strtod(cmd + 7, NULL), h = strtod(strchr(cmd + 7, ':') + 1, NULL);
            printf("%s %s -> %d\n", f->name, cmd, f->do_step(f->c, t, h, 1));
        } else if (strncmp(cmd, "run:", 4) == 0 || strncmp(cmd, "simulate:", 9) == 0) {
            int grid = cmd[0] == 's'; /* fmpy.simulate_fmu's: from n*H, to (n+1)*H */
            char *p = cmd + (grid ? 9 : 4);
            double h = strtod(p, &p);
            long steps = strtol(p + 1, &p, 10);
            unsigned vrs[64];
            size_t m = 0;
            for (p++; *p && m < 64; p += (*p == ',')) vrs[m++] = (unsigned)strtoul(p, &p, 10);
            double values[64];
            S worst = 0;
            for (long k = 0; k <= steps && worst <= 1; k++) {
                double t = (double)k * h;
                if (k > 0) {
                    double from = grid ? (double)(k - 1) * h : t - h;
                    S s = f->do_step(f->c, from, grid ? t - from : h, 1);
                    if (s > worst) worst = s;
                }
                S s = f->get_real(f->c, vrs, m, values);
                if (s > worst) worst = s;
                printf("row %s %.17g", f->name, t);
                for (size_t j = 0; j < m; j++) printf(" %.17g", values[j]);
                printf("\n");
            }
            printf("%s run -> %d\n", f->name, worst);
#ifndef _WIN32
        } else if (strncmp(cmd, "threads:", 8) == 0) {
            threads(f, cmd + 8);
#endif
        } else if (strcmp(cmd, "state") == 0) {
            void *state = NULL, *back = NULL;
            size_t size = 0;
            S worst = f->get_state(f->c, &state), s;
            if ((s = f->state_size(f->c, state, &size)) > worst) worst = s;
            char *bytes = calloc(size ? size : 1, 1);
            if ((s = f->serialize(f->c, state, bytes, size)) > worst) worst = s;
            if ((s = f->deserialize(f->c, bytes, size, &back)) > worst) worst = s;
            if ((s = f->set_state(f->c, back)) > worst) worst = s;
            if ((s = f->set_state(f->c, state)) > worst) worst = s;
            if ((s = f->free_state(f->c, &back)) > worst) worst = s;
            if ((s = f->free_state(f->c, &state)) > worst) worst = s;
            free(bytes);
            printf("%s state -> %d %zu\n", f->name, worst, size);
        } else if (strcmp(cmd, "free") == 0) {
            if (f->initialized) f->terminate(f->c);
            f->free_instance(f->c);
            printf("%s free -> 0\n", f->name);
        }
        fflush(stdout);
    }
    return 0;
}
