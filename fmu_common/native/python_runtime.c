/*
 * Finding, loading and starting the CPython an FMU runs on (see python_runtime.h).
 *
 * pythonfmu's binary embeds Python but does not link it: on Linux it needs a libpython in the
 * process's global scope (without one: "undefined symbol: _Py_NoneStruct"), on Windows a
 * python3.dll on the DLL search path. And an interpreter started from a library found that way
 * looks for its standard library beside the host's executable ("No module named 'math'" with
 * pyenv's library preloaded into fmusim). So the FMU does both itself, before pythonfmu's binary
 * is loaded.
 *
 * Order (the first that works is used; each one tried is noted for the log line of a failure):
 *   1. a Python already in the process (a Python host: FMPy, libcosimpy; or a C host where an
 *      earlier FMU started one): always that one, never a second (if its version does not fit,
 *      the FMU fails instead);
 *   2. DRIVE_FMU_PYTHON, if set: the path of a libpython3.X.so.1.0 (Windows: python3X.dll); when
 *      set it is the only candidate;
 *   3. a self-contained FMU's own interpreter (resources/python/, recorded in resources/
 *      drive_fmu_python.txt);
 *   4. the Python that built the FMU (its library's path, recorded in the same file);
 *   5. the standard names of the supported versions, newest first, through the system's loader
 *      search path (Windows: the DLL search path, then the registry of PEP 514).
 * A library whose version is not 3.PYTHON_MINOR_MIN-3.PYTHON_MINOR_MAX, a free-threaded build, or
 * one without its standard library beside it is skipped (and unloaded) before anything runs.
 *
 * Starting: the interpreter is isolated from the user's environment (isolated mode: no
 * PYTHON* variables, no user site, no site-packages), its home is where its library was found
 * (<home>/lib/python3.X on Linux, <home>\Lib on Windows) and its module search path is set
 * explicitly from there; signal handlers are left to the host. It is never finalized: it lives
 * until the process exits, shared by every FMU in the process.
 *
 * The C API is reached through dlsym/GetProcAddress with prototypes written here (no Python
 * headers): the legacy configuration API (Py_SetPythonHome, Py_SetPath, the Py_*Flag globals,
 * Py_InitializeEx), which every supported version has. Py_InitializeEx aborts the process when
 * it cannot import its codecs, so the standard library's landmarks are checked first.
 *
 * Two threads of a C host may instantiate two different FMUs of the project at once: each FMU's
 * binary is its own copy of this code, so a process-wide lock (an abstract Unix socket on Linux,
 * a named mutex on Windows, both named after the process id) makes the check-and-start atomic.
 */
#ifndef _WIN32
#define _GNU_SOURCE
#endif
#include "python_runtime.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
typedef HMODULE lib_t;
#define PATH_SEP '\\'
#define SEARCH_SEP ";"
#else
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <link.h>
#include <pthread.h>
#include <stddef.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>
typedef void *lib_t;
#define PATH_SEP '/'
#define SEARCH_SEP ":"
#endif

#define PATH_LEN 4096

python_api python;

/* ------------------------------------------------------------------ notes for the log line */
typedef struct {
    char text[3072];
    size_t len;
} notes_t;

static void note(notes_t *notes, const char *format, ...)
{
    if (notes->len + 4 >= sizeof(notes->text)) return;
    if (notes->len > 0) notes->len += (size_t)snprintf(notes->text + notes->len, sizeof(notes->text) - notes->len, "; ");
    va_list args;
    va_start(args, format);
    int n = vsnprintf(notes->text + notes->len, sizeof(notes->text) - notes->len, format, args);
    va_end(args);
    if (n > 0) notes->len = notes->len + (size_t)n < sizeof(notes->text) ? notes->len + (size_t)n : sizeof(notes->text) - 1;
}

/* ------------------------------------------------------------------ platform layer */
static int file_exists(const char *path);
static lib_t lib_open(const char *path, char *error, size_t n); /* a new library, not yet global */
static void lib_close(lib_t lib);
static void *lib_sym(lib_t lib, const char *name);
static int lib_path(void *symbol, char *path, size_t n); /* the file that holds symbol */
static int lib_make_global(lib_t lib, const char *path);
static int in_process(lib_t *lib, char *path, size_t n); /* 1: a Python is loaded in the process */
static int set_wide(lib_t lib, const char *function, const char *value);
static void *process_lock(void);
static void process_unlock(void *lock);

#ifdef _WIN32
static void to_wide(const char *s, wchar_t *w, size_t n)
{
    if (MultiByteToWideChar(CP_UTF8, 0, s, -1, w, (int)n) == 0) w[0] = 0;
}

static int file_exists(const char *path)
{
    wchar_t w[PATH_LEN];
    to_wide(path, w, PATH_LEN);
    DWORD a = GetFileAttributesW(w);
    return a != INVALID_FILE_ATTRIBUTES && !(a & FILE_ATTRIBUTE_DIRECTORY);
}

static void win_error(char *error, size_t n)
{
    DWORD code = GetLastError();
    wchar_t w[512];
    if (FormatMessageW(FORMAT_MESSAGE_FROM_SYSTEM | FORMAT_MESSAGE_IGNORE_INSERTS, NULL, code, 0, w, 512, NULL) == 0 ||
        WideCharToMultiByte(CP_UTF8, 0, w, -1, error, (int)n, NULL, NULL) == 0) {
        snprintf(error, n, "error %lu", (unsigned long)code);
    }
    for (char *p = error; *p; p++)
        if (*p == '\r' || *p == '\n') *p = ' ';
    size_t len = strlen(error);
    while (len > 0 && (error[len - 1] == ' ' || error[len - 1] == '.')) error[--len] = 0;
}

static lib_t lib_open(const char *path, char *error, size_t n)
{
    wchar_t w[PATH_LEN];
    to_wide(path, w, PATH_LEN);
    /* A full path: its dependencies (vcruntime140.dll) from its own folder. A bare name: the DLL
       search path. */
    int full = strchr(path, '\\') != NULL || strchr(path, '/') != NULL;
    lib_t lib = LoadLibraryExW(w, NULL, full ? LOAD_WITH_ALTERED_SEARCH_PATH : 0);
    if (lib == NULL) {
        if (GetLastError() == ERROR_MOD_NOT_FOUND)
            snprintf(error, n, "not found");
        else
            win_error(error, n);
    }
    return lib;
}

static void lib_close(lib_t lib) { FreeLibrary(lib); }

static void *lib_sym(lib_t lib, const char *name) { return (void *)GetProcAddress(lib, name); }

static int lib_path(void *symbol, char *path, size_t n)
{
    HMODULE module;
    wchar_t w[PATH_LEN];
    if (!GetModuleHandleExW(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCWSTR)symbol, &module) ||
        GetModuleFileNameW(module, w, PATH_LEN) == 0 ||
        WideCharToMultiByte(CP_UTF8, 0, w, -1, path, (int)n, NULL, NULL) == 0) {
        return -1;
    }
    return 0;
}

/* The pythonfmu binary imports python3.dll (the stable ABI's forwarder to python3X.dll): load
   the one beside python3X.dll, so that the binary's import finds it by name in the process. */
static int lib_make_global(lib_t lib, const char *path)
{
    char forwarder[PATH_LEN];
    snprintf(forwarder, sizeof(forwarder), "%s", path);
    char *slash = strrchr(forwarder, '\\');
    if (slash == NULL) slash = strrchr(forwarder, '/');
    snprintf(slash ? slash + 1 : forwarder, sizeof(forwarder) - (size_t)(slash ? slash + 1 - forwarder : 0),
             "python3.dll");
    char error[256];
    (void)lib;
    return lib_open(forwarder, error, sizeof(error)) != NULL ? 0 : -1;
}

static int in_process(lib_t *lib, char *path, size_t n)
{
    for (int minor = 0; minor <= 30; minor++) {
        wchar_t name[32];
        _snwprintf(name, 32, L"python3%d.dll", minor);
        HMODULE module = GetModuleHandleW(name);
        if (module != NULL) {
            wchar_t w[PATH_LEN];
            if (GetModuleFileNameW(module, w, PATH_LEN) == 0 ||
                WideCharToMultiByte(CP_UTF8, 0, w, -1, path, (int)n, NULL, NULL) == 0) {
                snprintf(path, n, "python3%d.dll", minor);
            }
            *lib = module;
            return 1;
        }
    }
    return 0;
}

static int set_wide(lib_t lib, const char *function, const char *value)
{
    void (*f)(const wchar_t *) = (void (*)(const wchar_t *))lib_sym(lib, function);
    static wchar_t kept[2][PATH_LEN * 2]; /* Py_SetPythonHome keeps the pointer until init */
    wchar_t *w = kept[strcmp(function, "Py_SetPath") == 0];
    if (f == NULL) return -1;
    to_wide(value, w, PATH_LEN * 2);
    f(w);
    return 0;
}

static void *process_lock(void)
{
    wchar_t name[64];
    _snwprintf(name, 64, L"Local\\drive-fmus-python-%lu", (unsigned long)GetCurrentProcessId());
    HANDLE mutex = CreateMutexW(NULL, FALSE, name);
    if (mutex != NULL) WaitForSingleObject(mutex, INFINITE);
    return mutex;
}

static void process_unlock(void *lock)
{
    if (lock == NULL) return;
    ReleaseMutex((HANDLE)lock);
    CloseHandle((HANDLE)lock);
}

#else /* Linux */

static int file_exists(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

static lib_t lib_open(const char *path, char *error, size_t n)
{
    /* RTLD_LOCAL: checked (version, standard library) before anything can bind to it */
    lib_t lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        const char *e = dlerror();
        snprintf(error, n, "%s", e ? e : "cannot load it");
    }
    return lib;
}

static void lib_close(lib_t lib)
{
    if (lib != RTLD_DEFAULT) dlclose(lib);
}

static void *lib_sym(lib_t lib, const char *name) { return dlsym(lib, name); }

static int lib_path(void *symbol, char *path, size_t n)
{
    Dl_info info;
    if (dladdr(symbol, &info) == 0 || info.dli_fname == NULL) return -1;
    char real[PATH_MAX];
    snprintf(path, n, "%s", realpath(info.dli_fname, real) ? real : info.dli_fname);
    return 0;
}

/* pythonfmu's binary resolves its Python symbols in the global scope. */
static int lib_make_global(lib_t lib, const char *path)
{
    if (lib == RTLD_DEFAULT) return 0;
    return dlopen(path, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL) != NULL ? 0 : -1;
}

static int find_libpython(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    const char *name = info->dlpi_name, *base = strrchr(name, '/');
    base = base ? base + 1 : name;
    if (strncmp(base, "libpython3", 10) == 0) {
        snprintf((char *)data, PATH_LEN, "%s", name);
        return 1;
    }
    return 0;
}

static int in_process(lib_t *lib, char *path, size_t n)
{
    /* A Python host's interpreter is in the global scope (a static python executable exports it). */
    void *symbol = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (symbol != NULL) {
        if (lib_path(symbol, path, n) != 0) snprintf(path, n, "the process");
        *lib = RTLD_DEFAULT; /* NULL: found by the return value */
        return 1;
    }
    /* A libpython loaded with RTLD_LOCAL (a plugin's embedded Python): that one, made global. */
    char found[PATH_LEN] = "";
    if (dl_iterate_phdr(find_libpython, found) && found[0]) {
        *lib = dlopen(found, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL);
        if (*lib != NULL) {
            snprintf(path, n, "%s", found);
            return 1;
        }
    }
    return 0;
}

static int set_wide(lib_t lib, const char *function, const char *value)
{
    void (*f)(const wchar_t *) = (void (*)(const wchar_t *))lib_sym(lib, function);
    wchar_t *(*decode)(const char *, size_t *) = (wchar_t * (*)(const char *, size_t *)) lib_sym(lib, "Py_DecodeLocale");
    if (f == NULL || decode == NULL) return -1;
    wchar_t *w = decode(value, NULL); /* kept: Py_SetPythonHome keeps the pointer until init */
    if (w == NULL) return -1;
    f(w);
    return 0;
}

static void *process_lock(void)
{
    int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) return NULL;
    struct sockaddr_un address;
    memset(&address, 0, sizeof(address));
    address.sun_family = AF_UNIX;
    int len = snprintf(address.sun_path + 1, sizeof(address.sun_path) - 1, "drive-fmus-python-%ld", (long)getpid());
    socklen_t size = (socklen_t)(offsetof(struct sockaddr_un, sun_path) + 1 + (size_t)len);
    for (int i = 0; i < 60000; i++) { /* up to a minute: another FMU is starting Python */
        if (bind(fd, (struct sockaddr *)&address, size) == 0) return (void *)(intptr_t)(fd + 1);
        if (errno != EADDRINUSE) break;
        struct timespec pause = {0, 1000000};
        nanosleep(&pause, NULL);
    }
    close(fd);
    return NULL; /* no lock to be had (sockets refused): go on without */
}

static void process_unlock(void *lock)
{
    if (lock != NULL) close((int)(intptr_t)lock - 1);
}
#endif

/* ------------------------------------------------------------------ versions and homes */
/* 3.<minor> from Py_GetVersion() ("3.11.7 (main, ...)"); -1 if it is no CPython 3, or free-threaded. */
static int version_of(lib_t lib, char *text, size_t n)
{
    const char *(*get_version)(void) = (const char *(*)(void))lib_sym(lib, "Py_GetVersion");
    int major = 0, minor = -1;
    if (get_version == NULL || sscanf(get_version(), "%d.%d", &major, &minor) != 2 || major != 3) {
        snprintf(text, n, "not a CPython 3 library");
        return -1;
    }
    snprintf(text, n, "3.%d", minor);
    if (strstr(get_version(), "free-threading") != NULL) {
        snprintf(text, n, "3.%d, a free-threaded build", minor);
        return -1;
    }
    return minor;
}

static int supported(int minor) { return minor >= PYTHON_MINOR_MIN && minor <= PYTHON_MINOR_MAX; }

static void parent(char *path)
{
    char *slash = strrchr(path, PATH_SEP);
#ifdef _WIN32
    char *other = strrchr(path, '/');
    if (other > slash) slash = other;
#endif
    if (slash != NULL) *slash = 0;
}

/*
 * The home and the module search path of the interpreter whose library is at `lib_file`.
 * Linux: <home>/lib(64)/python3.X/os.py above the library (pyenv, python.org and conda:
 * <home>/lib/libpython3.X.so.1.0; Debian: /usr/lib/x86_64-linux-gnu/). Windows: beside the DLL,
 * an installed Python's Lib\os.py or the embeddable distribution's python3X.zip.
 */
static int find_home(const char *lib_file, int minor, char *home, char *search, size_t n, notes_t *why)
{
    char dir[PATH_LEN], probe[PATH_LEN];
    snprintf(dir, sizeof(dir), "%s", lib_file);
    parent(dir);
#ifdef _WIN32
    snprintf(probe, sizeof(probe), "%s\\Lib\\os.py", dir);
    if (file_exists(probe)) {
        snprintf(home, n, "%s", dir);
        snprintf(search, n, "%s\\python3%d.zip;%s\\DLLs;%s\\Lib;%s", dir, minor, dir, dir, dir);
        return 0;
    }
    snprintf(probe, sizeof(probe), "%s\\python3%d.zip", dir, minor);
    if (file_exists(probe)) {
        snprintf(home, n, "%s", dir);
        snprintf(search, n, "%s;%s", probe, dir);
        return 0;
    }
    note(why, "%s: no standard library beside it (neither Lib\\os.py nor python3%d.zip)", lib_file, minor);
    return -1;
#else
    for (int up = 0; up < 4 && dir[0]; up++) {
        static const char *const libdirs[] = {"lib", "lib64"};
        for (int i = 0; i < 2; i++) {
            snprintf(probe, sizeof(probe), "%s/%s/python3.%d/os.py", dir, libdirs[i], minor);
            if (file_exists(probe)) {
                snprintf(home, n, "%s", dir);
                snprintf(search, n, "%s/lib/python3%d.zip:%s/%s/python3.%d:%s/%s/python3.%d/lib-dynload", dir, minor,
                         dir, libdirs[i], minor, dir, libdirs[i], minor);
                return 0;
            }
        }
        parent(dir);
    }
    note(why, "%s: no standard library above it (lib/python3.%d/os.py)", lib_file, minor);
    return -1;
#endif
}

/* ------------------------------------------------------------------ the C API */
static int bind_api(lib_t lib)
{
#define BIND(field, name) python.field = (__typeof__(python.field))lib_sym(lib, name)
    BIND(IsInitialized, "Py_IsInitialized");
    BIND(GILState_GetThisThreadState, "PyGILState_GetThisThreadState");
    BIND(GILState_Ensure, "PyGILState_Ensure");
    BIND(GILState_Release, "PyGILState_Release");
    BIND(Eval_SaveThread, "PyEval_SaveThread");
    BIND(Eval_RestoreThread, "PyEval_RestoreThread");
    BIND(ThreadState_Clear, "PyThreadState_Clear");
    BIND(ThreadState_DeleteCurrent, "PyThreadState_DeleteCurrent");
    BIND(MemoryView_FromMemory, "PyMemoryView_FromMemory");
    BIND(Object_CallMethod, "PyObject_CallMethod");
    BIND(Import_AddModule, "PyImport_AddModule");
    BIND(Module_GetDict, "PyModule_GetDict");
    BIND(Dict_SetItemString, "PyDict_SetItemString");
    BIND(DecRef, "Py_DecRef");
    BIND(Err_Clear, "PyErr_Clear");
    BIND(Dict_GetItemString, "PyDict_GetItemString");
    BIND(Dict_DelItemString, "PyDict_DelItemString");
    BIND(Tuple_GetItem, "PyTuple_GetItem");
    BIND(Tuple_Size, "PyTuple_Size");
    BIND(List_New, "PyList_New");
    BIND(List_SetItem, "PyList_SetItem");
    BIND(List_GetItem, "PyList_GetItem");
    BIND(List_Size, "PyList_Size");
    BIND(Float_FromDouble, "PyFloat_FromDouble");
    BIND(Float_AsDouble, "PyFloat_AsDouble");
    BIND(Long_FromUnsignedLong, "PyLong_FromUnsignedLong");
    BIND(Long_FromLong, "PyLong_FromLong");
    BIND(Long_AsLong, "PyLong_AsLong");
    BIND(Bool_FromLong, "PyBool_FromLong");
    BIND(Object_IsTrue, "PyObject_IsTrue");
    BIND(Object_CallFunctionObjArgs, "PyObject_CallFunctionObjArgs");
    BIND(Err_Occurred, "PyErr_Occurred");
    BIND(IncRef, "Py_IncRef");
#undef BIND
    python.none = lib_sym(lib, "_Py_NoneStruct");
    python.true_ = lib_sym(lib, "_Py_TrueStruct");
    return python.IsInitialized && python.GILState_GetThisThreadState && python.GILState_Ensure &&
                   python.GILState_Release && python.Eval_SaveThread && python.Eval_RestoreThread &&
                   python.ThreadState_Clear && python.ThreadState_DeleteCurrent &&
                   python.MemoryView_FromMemory && python.Object_CallMethod && python.Import_AddModule &&
                   python.Module_GetDict && python.Dict_SetItemString && python.DecRef && python.Err_Clear &&
                   python.Dict_GetItemString && python.Dict_DelItemString && python.Tuple_GetItem &&
                   python.Tuple_Size && python.List_New && python.List_SetItem && python.List_GetItem &&
                   python.List_Size && python.Float_FromDouble && python.Float_AsDouble &&
                   python.Long_FromUnsignedLong && python.Long_FromLong && python.Long_AsLong &&
                   python.Bool_FromLong && python.Object_IsTrue && python.Object_CallFunctionObjArgs &&
                   python.Err_Occurred && python.IncRef && python.none && python.true_
               ? 0
               : -1;
}

/* Isolated, home and search path set, no signal handlers; the GIL released after. */
static int initialize(lib_t lib, const char *home, const char *search, notes_t *why, const char *label)
{
    static const char *const flags[] = {"Py_IsolatedFlag", "Py_IgnoreEnvironmentFlag", "Py_NoUserSiteDirectory",
                                        "Py_NoSiteFlag"};
    for (size_t i = 0; i < sizeof(flags) / sizeof(flags[0]); i++) {
        int *flag = (int *)lib_sym(lib, flags[i]);
        if (flag != NULL) *flag = 1;
    }
    void (*init)(int) = (void (*)(int))lib_sym(lib, "Py_InitializeEx");
    if (init == NULL || set_wide(lib, "Py_SetPythonHome", home) != 0 || set_wide(lib, "Py_SetPath", search) != 0) {
        note(why, "%s: lacks the C API the FMU needs", label);
        return -1;
    }
    init(0);
    if (!python.IsInitialized()) {
        note(why, "%s: did not start", label);
        return -1;
    }
    python.Eval_SaveThread(); /* this thread keeps its state; pythonfmu takes the GIL per call */
    return 0;
}

/* Try one library; 0 when it runs (and is bound), else -1 with a note. */
static int try_library(const char *path, const char *label, notes_t *why, const char *bundle_search)
{
    char error[512], version[64], home[PATH_LEN], search[3 * PATH_LEN], file[PATH_LEN];
    lib_t lib = lib_open(path, error, sizeof(error));
    if (lib == NULL) {
        note(why, "%s: %s", label, strstr(error, "No such file") ? "not found" : error);
        return -1;
    }
    int minor = version_of(lib, version, sizeof(version));
    if (!supported(minor)) {
        note(why, "%s: version %s, not 3.%d-3.%d", label, version, PYTHON_MINOR_MIN, PYTHON_MINOR_MAX);
        lib_close(lib);
        return -1;
    }
    void *anchor = lib_sym(lib, "Py_GetVersion");
    if (lib_path(anchor, file, sizeof(file)) != 0) snprintf(file, sizeof(file), "%s", path);
    if (bundle_search != NULL) {
        snprintf(home, sizeof(home), "%s", file);
        parent(home);
        snprintf(search, sizeof(search), "%s", bundle_search);
    } else if (find_home(file, minor, home, search, sizeof(home), why) != 0) {
        lib_close(lib);
        return -1;
    }
    if (bind_api(lib) != 0 || lib_make_global(lib, file) != 0) {
        note(why, "%s: lacks the C API the FMU needs", label);
        lib_close(lib);
        return -1;
    }
    if (initialize(lib, home, search, why, label) != 0) return -1; /* loaded: stays (cannot be undone) */
    python.minor = minor;
    snprintf(python.origin, sizeof(python.origin), "%s", file);
    return 0;
}

/* ------------------------------------------------------------------ the FMU's record */
#ifdef _WIN32
#define PLATFORM "win64"
#define STANDARD_NAME "python3%d.dll"
#else
#define PLATFORM "linux64"
#define STANDARD_NAME "libpython3.%d.so.1.0"
#endif

typedef struct {
    char bundled[PATH_LEN]; /* a self-contained FMU's own library, and its search path */
    char bundled_search[3 * PATH_LEN];
    char built[PATH_LEN]; /* the library of the Python that built the FMU */
} record_t;

/* resources/drive_fmu_python.txt: lines "bundled|built <platform> <version> <path>" (a bundled
   path is relative to resources/, and its search path follows as a second line "search ..."). */
static void read_record(const char *resources, record_t *rec)
{
    char path[PATH_LEN], line[2 * PATH_LEN];
    memset(rec, 0, sizeof(*rec));
    snprintf(path, sizeof(path), "%s%cdrive_fmu_python.txt", resources, PATH_SEP);
#ifdef _WIN32
    wchar_t w[PATH_LEN];
    to_wide(path, w, PATH_LEN);
    FILE *f = _wfopen(w, L"r");
#else
    FILE *f = fopen(path, "r");
#endif
    if (f == NULL) return;
    int in_bundle = 0;
    while (fgets(line, sizeof(line), f) != NULL) {
        line[strcspn(line, "\r\n")] = 0;
        char kind[16], platform[16], version[16];
        int at = 0;
        if (line[0] == '#') continue;
        if (strncmp(line, "search ", 7) == 0 && in_bundle) {
            /* entries relative to resources/, separated by the platform's separator */
            size_t used = 0;
            for (char *item = line + 7; *item;) {
                size_t len = strcspn(item, SEARCH_SEP);
                used += (size_t)snprintf(rec->bundled_search + used, sizeof(rec->bundled_search) - used, "%s%s%c%.*s",
                                         used ? SEARCH_SEP : "", resources, PATH_SEP, (int)len, item);
                if (used >= sizeof(rec->bundled_search)) break;
                item += len + (item[len] != 0);
            }
            continue;
        }
        in_bundle = 0;
        if (sscanf(line, "%15s %15s %15s %n", kind, platform, version, &at) != 3 || at == 0) continue;
        if (strcmp(platform, PLATFORM) != 0) continue;
        if (strcmp(kind, "bundled") == 0) {
            snprintf(rec->bundled, sizeof(rec->bundled), "%s%c%s", resources, PATH_SEP, line + at);
            in_bundle = 1;
        } else if (strcmp(kind, "built") == 0) {
            snprintf(rec->built, sizeof(rec->built), "%s", line + at);
        }
    }
    fclose(f);
}

#ifdef _WIN32
/* PEP 514: HKCU, then HKLM, Software\Python\PythonCore\3.X\InstallPath (default value). */
static int registry_path(int minor, char *path, size_t n)
{
    static const HKEY roots[] = {HKEY_CURRENT_USER, HKEY_LOCAL_MACHINE};
    wchar_t key[96], value[PATH_LEN];
    _snwprintf(key, 96, L"Software\\Python\\PythonCore\\3.%d\\InstallPath", minor);
    for (int i = 0; i < 2; i++) {
        DWORD size = sizeof(value);
        if (RegGetValueW(roots[i], key, NULL, RRF_RT_REG_SZ, NULL, value, &size) == ERROR_SUCCESS) {
            char dir[PATH_LEN];
            if (WideCharToMultiByte(CP_UTF8, 0, value, -1, dir, (int)sizeof(dir), NULL, NULL) == 0) continue;
            size_t len = strlen(dir);
            while (len > 0 && (dir[len - 1] == '\\' || dir[len - 1] == '/')) dir[--len] = 0;
            snprintf(path, n, "%s\\python3%d.dll", dir, minor);
            return 0;
        }
    }
    return -1;
}
#endif

/* ------------------------------------------------------------------ the search */
static int use_in_process(lib_t lib, const char *where, notes_t *why)
{
    char version[64];
    int minor = version_of(lib, version, sizeof(version));
    if (!supported(minor)) {
        note(why, "the process already runs Python %s (%s), and this FMU needs 3.%d-3.%d; a second "
                  "interpreter cannot be loaded beside it", version, where, PYTHON_MINOR_MIN, PYTHON_MINOR_MAX);
        return -1;
    }
    if (bind_api(lib) != 0 || lib_make_global(lib, where) != 0) {
        note(why, "the process's Python (%s) lacks the C API the FMU needs", where);
        return -1;
    }
    if (!python.IsInitialized()) { /* loaded but not started (a host linked it): start it */
        char home[PATH_LEN], search[3 * PATH_LEN];
        if (find_home(where, minor, home, search, sizeof(home), why) != 0 ||
            initialize(lib, home, search, why, where) != 0) {
            return -1;
        }
    }
    python.minor = minor;
    snprintf(python.origin, sizeof(python.origin), "the process's Python %s (%s)", version, where);
    return 0;
}

static int search(const char *binary_dir, notes_t *why)
{
    char where[PATH_LEN], resources[PATH_LEN], label[PATH_LEN + 64];
    lib_t running;
    if (in_process(&running, where, sizeof(where))) return use_in_process(running, where, why);

    const char *chosen = getenv("DRIVE_FMU_PYTHON");
    if (chosen != NULL && chosen[0] != 0) { /* the user's choice: that one or none */
        snprintf(label, sizeof(label), "DRIVE_FMU_PYTHON=%s", chosen);
        return try_library(chosen, label, why, NULL);
    }
    note(why, "DRIVE_FMU_PYTHON is not set");

    /* binaries/<platform>/ -> resources/ */
    snprintf(resources, sizeof(resources), "%s", binary_dir);
    parent(resources);
    parent(resources);
    snprintf(resources + strlen(resources), sizeof(resources) - strlen(resources), "%cresources", PATH_SEP);
    record_t rec;
    read_record(resources, &rec);
    if (rec.bundled[0]) {
        if (try_library(rec.bundled, "the FMU's own interpreter", why, rec.bundled_search) == 0) return 0;
    }
    if (rec.built[0]) {
        snprintf(label, sizeof(label), "%s (the Python that built the FMU)", rec.built);
        if (try_library(rec.built, label, why, NULL) == 0) return 0;
    }
    for (int minor = PYTHON_MINOR_MAX; minor >= PYTHON_MINOR_MIN; minor--) {
        char name[64];
        snprintf(name, sizeof(name), STANDARD_NAME, minor);
        if (try_library(name, name, why, NULL) == 0) return 0;
#ifdef _WIN32
        char registered[PATH_LEN];
        if (registry_path(minor, registered, sizeof(registered)) == 0) {
            snprintf(label, sizeof(label), "%s (registered)", registered);
            if (try_library(registered, label, why, NULL) == 0) return 0;
        }
#endif
    }
    return -1;
}

int python_start(const char *binary_dir, char *why, size_t why_size)
{
#ifndef _WIN32
    static pthread_mutex_t mutex = PTHREAD_MUTEX_INITIALIZER;
#define LOCK() pthread_mutex_lock(&mutex)
#define UNLOCK() pthread_mutex_unlock(&mutex)
#else
    static SRWLOCK mutex = SRWLOCK_INIT;
#define LOCK() AcquireSRWLockExclusive(&mutex)
#define UNLOCK() ReleaseSRWLockExclusive(&mutex)
#endif
    static volatile int started = 0;
    if (started) return 0;
    LOCK();
    int result = 0;
    if (!started) {
        void *lock = process_lock();
        notes_t notes = {{0}, 0};
        result = search(binary_dir, &notes);
        process_unlock(lock);
        if (result == 0) {
            started = 1;
        } else {
            snprintf(why, why_size,
                     "cannot start Python: %s. This FMU runs on CPython 3.%d-3.%d with its shared library (Linux: "
                     "libpython3.X.so.1.0, on Debian and Ubuntu the package libpython3.X; Windows: python3X.dll); "
                     "install one, or set DRIVE_FMU_PYTHON to the path of that library",
                     notes.text, PYTHON_MINOR_MIN, PYTHON_MINOR_MAX);
        }
    }
    UNLOCK();
    return result;
#undef LOCK
#undef UNLOCK
}
