/*
 * A small FMI 2.0 Co-Simulation host of the project's own, for the tests (tests/test_runtime.py):
 * it loads extracted FMUs as any C host does (no Python in its process, nothing preloaded) and
 * runs a little script of FMI calls given on its command line, printing what each returned.
 * Built with gcc for Linux and with MinGW-w64 for Windows (run under Wine).
 *
 *     fmu_host [--fmu DIR MODEL GUID NAME] ... COMMAND ...
 *
 * Each --fmu loads and instantiates one FMU (extracted into DIR) as instance NAME; the commands
 * then apply to the last one loaded unless prefixed with "@NAME:". Commands:
 *     init                 fmi2SetupExperiment(t0 = 0) and fmi2EnterInitializationMode
 *     exit                 fmi2ExitInitializationMode
 *     real:VR=VALUE        fmi2SetReal (VALUE may be nan, inf, -inf)
 *     get:VR               fmi2GetReal
 *     dostep:T:H           one fmi2DoStep
 *     run:H:N:VR,VR,...    N fmi2DoSteps of H from t = 0 (after init/exit), each step's outputs
 *                          printed as "row t v1 v2 ..." with %.17g (all instances step together)
 *     free                 fmi2Terminate (if initialized) and fmi2FreeInstance
 *     pythons              the number of CPython libraries mapped in the process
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

static int pythons(void)
{
    int count = 0;
#ifdef _WIN32
    HMODULE modules[1024];
    DWORD needed;
    if (EnumProcessModules(GetCurrentProcess(), modules, sizeof(modules), &needed)) {
        for (DWORD i = 0; i < needed / sizeof(HMODULE); i++) {
            char name[MAX_PATH];
            if (GetModuleBaseNameA(GetCurrentProcess(), modules[i], name, MAX_PATH) &&
                _strnicmp(name, "python3", 7) == 0 && _stricmp(name, "python3.dll") != 0)
                count++;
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
#endif
    return count;
}

static int open_fmu(Fmu *f, const char *dir, const char *model, const char *guid, const char *name)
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
#undef GET
    f->c = f->instantiate(name, 1 /* fmi2CoSimulation */, guid, uri, &callbacks, 0, 0);
    printf("%s instantiate -> %s\n", name, f->c ? "ok" : "NULL");
    fflush(stdout);
    return f->c ? 0 : -1;
}

static double number(const char *text)
{
    if (strcmp(text, "nan") == 0) return NAN;
    if (strcmp(text, "inf") == 0) return INFINITY;
    if (strcmp(text, "-inf") == 0) return -INFINITY;
    return strtod(text, NULL);
}

int main(int argc, char **argv)
{
    Fmu fmus[16];
    int n = 0, i = 1;
    setvbuf(stdout, NULL, _IOLBF, 0);
    while (i + 4 < argc + 1 && strcmp(argv[i], "--fmu") == 0 && n < 16) {
        if (open_fmu(&fmus[n], argv[i + 1], argv[i + 2], argv[i + 3], argv[i + 4]) != 0) return 2;
        n++;
        i += 5;
    }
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
        if (strcmp(cmd, "pythons") == 0) {
            printf("process pythons -> %d\n", pythons());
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
        } else if (strncmp(cmd, "run:", 4) == 0) {
            char *p = cmd + 4;
            double h = strtod(p, &p);
            long steps = strtol(p + 1, &p, 10);
            unsigned vrs[64];
            size_t m = 0;
            for (p++; *p && m < 64; p += (*p == ',')) vrs[m++] = (unsigned)strtoul(p, &p, 10);
            double values[64];
            S worst = 0;
            for (long k = 0; k <= steps && worst <= 1; k++) {
                double t = (double)k * h;
                for (int j = 0; j < n; j++) {
                    if (k > 0) {
                        S s = fmus[j].do_step(fmus[j].c, t - h, h, 1);
                        if (s > worst) worst = s;
                    }
                }
                S s = f->get_real(f->c, vrs, m, values);
                if (s > worst) worst = s;
                printf("row %.17g", t);
                for (size_t j = 0; j < m; j++) printf(" %.17g", values[j]);
                printf("\n");
            }
            printf("%s run -> %d\n", f->name, worst);
        } else if (strcmp(cmd, "free") == 0) {
            if (f->initialized) f->terminate(f->c);
            f->free_instance(f->c);
            printf("%s free -> 0\n", f->name);
        }
        fflush(stdout);
    }
    return 0;
}
