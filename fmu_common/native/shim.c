/*
 * The binary of every FMU of the project (binaries/linux64/<model>.so, binaries/win64/<model>.dll).
 * It exports the FMI 2.0 Co-Simulation API and forwards each call to pythonfmu 0.7's own binary,
 * shipped beside it as libpythonfmu-export.so (pythonfmu-export.dll). The host's fmi2Component is
 * this shim's Context; pythonfmu's component is inside it. What it adds:
 *
 * Python. Before pythonfmu's binary is loaded, python_start() (python_runtime.c) makes sure a
 * supported CPython runs in the process: the host's, or one it finds and starts itself, isolated.
 * Where none can be had, fmi2Instantiate logs one line (through the host's logger, or on stderr
 * without one) that says what was tried and how to point the FMU at a Python, and returns NULL.
 *
 * Status. pythonfmu's binary can only answer fmi2OK, fmi2Discard (do_step returned False) or
 * fmi2Fatal (a Python exception); its win64 binary even answers OK to everything the slave
 * refused. FMI asks for fmi2Error on a bad parameter or input. Each Context holds a status word;
 * right after fmi2Instantiate (and fmi2Reset, which makes a new Python object) the shim hands the
 * Python slave a writable memoryview of it (in the module _drive_fmu_status, keyed by its address,
 * announced through fmi2SetString on the reserved value reference STATUS_WORD_VR, which is in no
 * modelDescription). The slave (fmu_common/slave.py, DriveSlave.error) writes the worst status it
 * logged there; the shim clears the word before forwarding a call and returns the worse of it and
 * the binary's status. No extra Python crossing, and no ctypes on the Python side.
 *
 * Exceptions. After a Python exception pythonfmu releases the instance's Python objects (and
 * answers fmi2Fatal), then releases them again at fmi2FreeInstance: a double Py_DECREF, freed
 * objects still referenced, heap corruption later (valgrind: invalid reads in the garbage
 * collector). So no exception may leave the slave's methods: DriveSlave guards them. What the shim
 * adds: a state deserialized to None (the slave could not read the bytes), a serialized size of 0
 * (the slave could not write them) and NULL FMU states (pythonfmu would dereference them, or raise
 * inside its binary) are refused with fmi2Error.
 *
 * Direct calls. pythonfmu's binary spends more on each call than the slave's own Python: it looks
 * the method up by name, builds its arguments from a format, then asks the slave for its log
 * queue by name and builds four strings to read it (about 10 k instructions, 1-2 us). The hot
 * calls (get and set of Real, Integer, Boolean; doStep) the shim makes itself: at the binding
 * above the slave also registers its bound methods and its log queue (DIRECT_CALLS in
 * fmu_common/slave.py); the shim calls them with the same arguments, and only when the queue
 * holds a message does it make one empty getReal through pythonfmu's binary, which sends the
 * messages the usual way. It also keeps the last successful time that fmi2GetRealStatus reports.
 * Every other call, and every call of a slave that did not register, goes through pythonfmu.
 *
 * Logging. pythonfmu's binary drops every message unless the host enabled debug logging. Errors
 * and warnings must reach the host whatever loggingOn says, so the shim instantiates the binary
 * with logging on and filters in its own logger: status >= fmi2Warning always passes, the rest
 * only while the host has logging on.
 *
 * Thread states. pythonfmu wraps each call in PyGILState_Ensure/Release. In a host thread that has
 * no Python thread state (every C or C++ host; libcosim's worker threads) that creates and deletes
 * a thread state and its frame stack on every call (strace: one mmap/munmap pair per crossing).
 * The first time such a thread calls in, the shim creates one state for it (Ensure) and releases
 * the GIL while keeping it (PyEval_SaveThread): the state's gilstate counter stays >= 1, so
 * pythonfmu's Ensure/Release only take and release the GIL. The state is deleted when the thread
 * exits (a pthread key's destructor; on Windows a fiber-local slot's callback), with
 * PyThreadState_DeleteCurrent: PyGILState_Release would need Python's own thread-local key, which
 * glibc may have cleared before it calls this destructor. A thread that
 * already has a state (a Python host, e.g. FMPy through ctypes, or one kept by another FMU) is
 * left alone.
 *
 * Exit (Linux). pythonfmu keeps its Python state in a static std::shared_ptr, and resets it in its
 * unload hook (__attribute__((destructor)) -> finalizePythonInterpreter). Its binary is never
 * unloaded (glibc marks it NODELETE for its C++ "unique" symbols), so that hook runs only at exit,
 * from _dl_fini, after the exit handlers have already destroyed the shared_ptr (C++ static
 * destructor, __cxa_atexit): its control block is released a second time, a 128-byte block freed
 * earlier (valgrind: invalid read in finalizePythonInterpreter) that may belong to someone else by
 * then ("corrupted double-linked list" aborts at exit). Right after loading the binary, the shim
 * registers the binary's own finalizePythonInterpreter as an exit handler: registered after the
 * static destructor, it runs before it and empties the shared_ptr, so the destructor and the
 * unload hook both find it empty. The binary is loaded with RTLD_NODELETE (what glibc does
 * anyway), so that handler's code is there at exit whether or not the host unloaded this shim.
 */
#ifndef _WIN32
#define _GNU_SOURCE
#endif
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "python_runtime.h"

#ifdef _WIN32
#include <windows.h>
#define EXPORT __declspec(dllexport)
#define INNER_NAME "pythonfmu-export.dll"
#else
#include <dlfcn.h>
#include <pthread.h>
#define EXPORT __attribute__((visibility("default")))
#define INNER_NAME "libpythonfmu-export.so"
#endif

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* Must match fmu_common.slave.STATUS_WORD_VR. */
static const fmi2ValueReference STATUS_WORD_VR = 2147480001u;
#define PyBUF_WRITE 0x200

/* ------------------------------------------------------------------ this binary and pythonfmu's */
static char binary_dir[4096] = "";
static void *inner = NULL;

#ifdef _WIN32
static void find_binary_dir(void)
{
    HMODULE self;
    wchar_t w[4096];
    if (GetModuleHandleExW(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                           (LPCWSTR)&find_binary_dir, &self) &&
        GetModuleFileNameW(self, w, 4096) > 0 &&
        WideCharToMultiByte(CP_UTF8, 0, w, -1, binary_dir, (int)sizeof(binary_dir), NULL, NULL) > 0) {
        char *slash = strrchr(binary_dir, '\\');
        if (slash) *slash = 0;
    }
}

static int load_inner(char *why, size_t n)
{
    char path[4200];
    wchar_t w[4200];
    snprintf(path, sizeof(path), "%s\\" INNER_NAME, binary_dir);
    MultiByteToWideChar(CP_UTF8, 0, path, -1, w, 4200);
    inner = LoadLibraryExW(w, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    if (inner == NULL) {
        snprintf(why, n,
                 "cannot load %s (Windows error %lu; it needs the Microsoft Visual C++ 2015-2022 runtime, "
                 "msvcp140.dll)", path, (unsigned long)GetLastError());
        return -1;
    }
    return 0;
}

static void *sym(const char *name) { return inner ? (void *)GetProcAddress((HMODULE)inner, name) : NULL; }
#else
extern int __cxa_atexit(void (*func)(void *), void *arg, void *dso_handle);

static void find_binary_dir(void)
{
    Dl_info info;
    if (dladdr((void *)&find_binary_dir, &info) != 0 && info.dli_fname != NULL) {
        snprintf(binary_dir, sizeof(binary_dir), "%s", info.dli_fname);
        char *slash = strrchr(binary_dir, '/');
        if (slash) *slash = 0;
    }
}

static int load_inner(char *why, size_t n)
{
    char path[4200];
    snprintf(path, sizeof(path), "%s/" INNER_NAME, binary_dir);
    void *already = dlopen(path, RTLD_NOW | RTLD_NOLOAD); /* loaded by an earlier copy of this shim */
    if (already != NULL) dlclose(already);
    inner = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (inner == NULL) {
        const char *e = dlerror();
        snprintf(why, n, "cannot load %s: %s", path, e ? e : "?");
        return -1;
    }
    void (*finalize)(void) = (void (*)(void))dlsym(inner, "finalizePythonInterpreter");
    if (already == NULL && finalize != NULL) {
        /* See "Exit". dso_handle NULL: run at exit only. The handler takes no argument; calling it
           with one is harmless in the x86-64 ABI. */
        __cxa_atexit((void (*)(void *))finalize, NULL, NULL);
    }
    return 0;
}

static void *sym(const char *name) { return inner ? dlsym(inner, name) : NULL; }
#endif

/* Python, then pythonfmu's binary: once per process for this FMU (a failure is tried again at the
   next fmi2Instantiate, e.g. after the user set DRIVE_FMU_PYTHON). */
static int ready(char *why, size_t n)
{
#ifdef _WIN32
    static SRWLOCK mutex = SRWLOCK_INIT;
    AcquireSRWLockExclusive(&mutex);
#else
    static pthread_mutex_t mutex = PTHREAD_MUTEX_INITIALIZER;
    pthread_mutex_lock(&mutex);
#endif
    int result = 0;
    if (inner == NULL) {
        if (binary_dir[0] == 0) find_binary_dir();
        result = python_start(binary_dir, why, n) == 0 ? load_inner(why, n) : -1;
    }
#ifdef _WIN32
    ReleaseSRWLockExclusive(&mutex);
#else
    pthread_mutex_unlock(&mutex);
#endif
    return result;
}

/* ------------------------------------------------------------------ thread states */
static __thread int thread_checked = 0;

static void release_thread_state(void *tstate)
{
    /* The thread exits: take its state back and delete it. Not with PyGILState_Release: glibc may
       already have cleared Python's own thread-local key of this thread (keys made before ours). */
    if (tstate != NULL && python.IsInitialized()) {
        python.Eval_RestoreThread(tstate);
        python.ThreadState_Clear(tstate);
        python.ThreadState_DeleteCurrent(); /* and releases the GIL */
    }
}

#ifdef _WIN32
static DWORD thread_state_slot = FLS_OUT_OF_INDEXES;
static void WINAPI release_thread_state_fls(void *tstate) { release_thread_state(tstate); }
static int keep_for_thread(void *tstate)
{
    static INIT_ONCE once = INIT_ONCE_STATIC_INIT;
    if (InitOnceBeginInitialize(&once, 0, NULL, NULL)) {
        thread_state_slot = FlsAlloc(release_thread_state_fls);
        InitOnceComplete(&once, 0, NULL);
    }
    return thread_state_slot != FLS_OUT_OF_INDEXES && FlsSetValue(thread_state_slot, tstate);
}
#else
static pthread_key_t thread_state_key;
static int have_thread_state_key = 0;
static void make_key(void) { have_thread_state_key = pthread_key_create(&thread_state_key, release_thread_state) == 0; }
static int keep_for_thread(void *tstate)
{
    static pthread_once_t once = PTHREAD_ONCE_INIT;
    pthread_once(&once, make_key);
    return have_thread_state_key && pthread_setspecific(thread_state_key, tstate) == 0;
}

__attribute__((destructor)) static void unload(void)
{
    /* A thread exiting after this shim is gone must not call release_thread_state: its state is
       then left to the interpreter. pythonfmu's binary stays loaded (see "Exit"). */
    if (have_thread_state_key) pthread_key_delete(thread_state_key);
}
#endif

/* See "Thread states". Called before each forwarded call: after the first, one TLS read. */
static inline void keep_thread_state(void)
{
    if (thread_checked) return;
    thread_checked = 1;
    if (python.GILState_GetThisThreadState() != NULL) return; /* Python's own thread, or kept already */
    python.GILState_Ensure();                                /* a new state, gilstate counter 1, GIL held */
    void *tstate = python.Eval_SaveThread();                 /* GIL released, state kept */
    if (!keep_for_thread(tstate)) release_thread_state(tstate);
}

/* ------------------------------------------------------------------ instances */
/* The slave's entry points the shim calls directly (see "Direct calls"), in the order of the
   tuple fmu_common.slave.DriveSlave.set_string registers (DIRECT_CALLS there). */
enum { GET_REAL, SET_REAL, DO_STEP, GET_INTEGER, SET_INTEGER, GET_BOOLEAN, SET_BOOLEAN, LOG_QUEUE, N_DIRECT };

typedef struct Context {
    fmi2Component component; /* pythonfmu's */
    int status;              /* worst status the Python slave recorded during the current call */
    int logging_on;
    void *direct[N_DIRECT];  /* new references, or all NULL: every call through pythonfmu's binary */
    double last_successful_time;
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    char name[256];
} Context;

#define INNER (((Context *)c)->component)
#define ARGS(...) __VA_ARGS__

/* Pass a text as the format, with '%' doubled and no arguments: right for printf-style host
   loggers and readable for hosts that take the message as it is (ctypes callbacks). */
static void log_text(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, const char *category,
                     const char *text)
{
    char escaped[8192];
    size_t j = 0;
    for (size_t i = 0; text[i] != '\0' && j + 2 < sizeof(escaped); i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    host->logger(host->componentEnvironment, name, status, category, escaped);
}

static void shim_log(Context *ctx, fmi2Status status, const char *message)
{
    if (ctx->host.logger != NULL)
        log_text(&ctx->host, ctx->name, status, status == fmi2Warning ? "logStatusWarning" : "logStatusError", message);
}

static void filtered_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                            fmi2String message, ...)
{
    Context *ctx = (Context *)env;
    if (ctx == NULL || ctx->host.logger == NULL) return;
    if (status < fmi2Warning && !ctx->logging_on) return;
    char buffer[4096];
    va_list args;
    va_start(args, message);
    vsnprintf(buffer, sizeof(buffer), message, args);
    va_end(args);
    log_text(&ctx->host, name, status, category, buffer);
}

/* Give the Python slave a view of this instance's status word (see "Status"). */
static void bind_status_word(Context *ctx)
{
    typedef fmi2Status (*set_t)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2String *);
    set_t set = (set_t)sym("fmi2SetString");
    char key[32];
    fmi2String value = key;
    snprintf(key, sizeof(key), "%p", (void *)&ctx->status);
    int gil = python.GILState_Ensure();
    void *bytes = python.MemoryView_FromMemory((char *)&ctx->status, (ptrdiff_t)sizeof(ctx->status), PyBUF_WRITE);
    void *word = bytes ? python.Object_CallMethod(bytes, "cast", "s", "i") : NULL;
    void *module = python.Import_AddModule("_drive_fmu_status"); /* borrowed */
    void *words = module ? python.Module_GetDict(module) : NULL;  /* borrowed */
    int kept = word != NULL && words != NULL && python.Dict_SetItemString(words, key, word) == 0;
    if (word) python.DecRef(word);
    if (bytes) python.DecRef(bytes);
    if (!kept) python.Err_Clear();
    python.GILState_Release(gil);
    if (!kept || set == NULL || set(ctx->component, &STATUS_WORD_VR, 1, &value) != fmi2OK) {
        shim_log(ctx, fmi2Warning, "the slave did not take its status word; errors may read as OK");
        return;
    }
    /* The slave registered its entry points under "direct <key>" (see "Direct calls"). */
    char direct_key[48];
    snprintf(direct_key, sizeof(direct_key), "direct %s", key);
    gil = python.GILState_Ensure();
    void *entries = python.Dict_GetItemString(words, direct_key); /* borrowed */
    if (entries != NULL && python.Tuple_Size(entries) == N_DIRECT) {
        for (int i = 0; i < N_DIRECT; i++) {
            ctx->direct[i] = python.Tuple_GetItem(entries, i);
            python.IncRef(ctx->direct[i]);
        }
    }
    if (entries != NULL) python.Dict_DelItemString(words, direct_key);
    python.Err_Clear();
    python.GILState_Release(gil);
}

/* Drop the references to the slave's entry points (before fmi2FreeInstance and fmi2Reset). */
static void unbind_direct(Context *ctx)
{
    if (ctx->direct[0] == NULL) return;
    int gil = python.GILState_Ensure();
    for (int i = 0; i < N_DIRECT; i++) {
        python.DecRef(ctx->direct[i]);
        ctx->direct[i] = NULL;
    }
    python.GILState_Release(gil);
}

/* The worse of the binary's status and the status word (do_step returning False, fmi2Discard,
   with an error recorded means rejected: fmi2Error). */
static inline fmi2Status checked(const Context *ctx, fmi2Status s)
{
    return (s != fmi2Fatal && ctx->status > (int)s) ? (fmi2Status)ctx->status : s;
}

/* Clear the status word, forward, check. A call that would hand pythonfmu a NULL FMU state
   (it would dereference it, or raise inside its binary: fmi2Fatal) is refused instead. */
#define FORWARD_CHECKED_IF(name, params, args, valid)                                              \
    EXPORT fmi2Status name params                                                                  \
    {                                                                                              \
        static fmi2Status(*f) params = NULL;                                                       \
        if (f == NULL) f = (fmi2Status(*) params)sym(#name);                                       \
        if (f == NULL || c == NULL) return fmi2Error;                                              \
        if (!(valid)) {                                                                            \
            shim_log((Context *)c, fmi2Error, #name ": the FMU state is NULL");                   \
            return fmi2Error;                                                                      \
        }                                                                                          \
        keep_thread_state();                                                                       \
        ((Context *)c)->status = fmi2OK;                                                           \
        return checked((Context *)c, f(args));                                                     \
    }
#define FORWARD_CHECKED(name, params, args) FORWARD_CHECKED_IF(name, params, ARGS(args), 1)

/* Calls that do not reach Python. */
#define FORWARD(name, params, args)                                                                \
    EXPORT fmi2Status name params                                                                  \
    {                                                                                              \
        static fmi2Status(*f) params = NULL;                                                       \
        if (f == NULL) f = (fmi2Status(*) params)sym(#name);                                       \
        if (f == NULL || c == NULL) return fmi2Error;                                              \
        return f(args);                                                                            \
    }

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    typedef fmi2Component (*inst_t)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                    const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
    const char *name = instanceName ? instanceName : "";
    char why[4096];
    if (ready(why, sizeof(why)) != 0) {
        if (functions != NULL && functions->logger != NULL) {
            log_text(functions, name, fmi2Error, "logStatusError", why);
        } else {
            fprintf(stderr, "%s: %s\n", name, why);
            fflush(stderr);
        }
        return NULL;
    }
    inst_t f = (inst_t)sym("fmi2Instantiate");
    if (functions == NULL || f == NULL) return NULL;
    Context *ctx = (Context *)calloc(1, sizeof(Context));
    if (ctx == NULL) return NULL;
    snprintf(ctx->name, sizeof(ctx->name), "%s", name);
    ctx->host = *functions;
    ctx->mine = *functions;
    ctx->mine.logger = filtered_logger;
    ctx->mine.stepFinished = NULL; /* no asynchronous doStep */
    ctx->mine.componentEnvironment = ctx;
    ctx->logging_on = loggingOn;
    keep_thread_state();
    ctx->component = f(instanceName, fmuType, fmuGUID, fmuResourceLocation, &ctx->mine, visible, 1);
    if (ctx->component == NULL) {
        free(ctx);
        return NULL;
    }
    bind_status_word(ctx);
    return ctx;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    void (*f)(fmi2Component) = (void (*)(fmi2Component))sym("fmi2FreeInstance");
    if (f == NULL || c == NULL) return;
    keep_thread_state();
    unbind_direct((Context *)c);
    f(INNER);
    free(c); /* after: pythonfmu's logger points into it */
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
{
    typedef fmi2Status (*dbg_t)(fmi2Component, fmi2Boolean, size_t, const fmi2String[]);
    dbg_t f = (dbg_t)sym("fmi2SetDebugLogging");
    if (f == NULL || c == NULL) return fmi2Error;
    ((Context *)c)->logging_on = on;
    /* keep the binary's logging on: the filter above drops what the host did not ask for */
    return f(INNER, 1, n, cat);
}

EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    fmi2Status (*f)(fmi2Component) = (fmi2Status(*)(fmi2Component))sym("fmi2Reset");
    if (f == NULL || c == NULL) return fmi2Error;
    keep_thread_state();
    unbind_direct((Context *)c);
    fmi2Status s = f(INNER);
    if (s <= fmi2Warning) bind_status_word((Context *)c); /* a new Python object */
    return s;
}

/* See "Exceptions": a None state means the slave could not read the bytes. */
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *state)
{
    typedef fmi2Status (*des_t)(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *);
    typedef fmi2Status (*free_t)(fmi2Component, fmi2FMUstate *);
    des_t f = (des_t)sym("fmi2DeSerializeFMUstate");
    if (f == NULL || c == NULL || state == NULL) return fmi2Error;
    keep_thread_state();
    fmi2Status s = f(INNER, b, n, state);
    if (s <= fmi2Warning && *state != NULL && *state == python.none) {
        ((free_t)sym("fmi2FreeFMUstate"))(INNER, state);
        *state = NULL;
        shim_log((Context *)c, fmi2Error, "fmi2DeSerializeFMUstate: the bytes are not a state serialized by this FMU");
        return fmi2Error;
    }
    return s;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *n)
{
    typedef fmi2Status (*size_t_)(fmi2Component, fmi2FMUstate, size_t *);
    size_t_ f = (size_t_)sym("fmi2SerializedFMUstateSize");
    if (f == NULL || c == NULL || n == NULL) return fmi2Error;
    if (state == NULL) {
        shim_log((Context *)c, fmi2Error, "fmi2SerializedFMUstateSize: the FMU state is NULL");
        return fmi2Error;
    }
    keep_thread_state();
    fmi2Status s = f(INNER, state, n);
    if (s <= fmi2Warning && *n == 0) {
        shim_log((Context *)c, fmi2Error, "fmi2SerializedFMUstateSize: the state could not be serialized");
        return fmi2Error;
    }
    return s;
}

/* The host may not set the reserved reference: only bind_status_word does (it calls the binary). */
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
{
    typedef fmi2Status (*set_t)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2String[]);
    set_t f = (set_t)sym("fmi2SetString");
    if (f == NULL || c == NULL) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == STATUS_WORD_VR) {
            shim_log((Context *)c, fmi2Error, "fmi2SetString: unknown value reference 2147480001");
            return fmi2Error;
        }
    }
    keep_thread_state();
    ((Context *)c)->status = fmi2OK;
    return checked((Context *)c, f(INNER, vr, n, v));
}

FORWARD_CHECKED(fmi2SetupExperiment,
                (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef, fmi2Real t1),
                ARGS(INNER, tolDef, tol, t0, stopDef, t1))
FORWARD_CHECKED(fmi2EnterInitializationMode, (fmi2Component c), ARGS(INNER))
FORWARD_CHECKED(fmi2ExitInitializationMode, (fmi2Component c), ARGS(INNER))
FORWARD_CHECKED(fmi2Terminate, (fmi2Component c), ARGS(INNER))
FORWARD_CHECKED(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED_IF(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), ARGS(INNER, s), s != NULL)
FORWARD_CHECKED_IF(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), ARGS(INNER, s), s != NULL)
FORWARD_CHECKED_IF(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), ARGS(INNER, s), s != NULL)
FORWARD_CHECKED_IF(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),
                   ARGS(INNER, s, b, n), s != NULL && (b != NULL || n == 0))
FORWARD(fmi2GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz,
         const fmi2Real dv[], fmi2Real dz[]),
        ARGS(INNER, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]),
        ARGS(INNER, vr, n, o, v))
FORWARD(fmi2GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]),
        ARGS(INNER, vr, n, o, v))
FORWARD(fmi2CancelStep, (fmi2Component c), ARGS(INNER))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), ARGS(INNER, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), ARGS(INNER, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), ARGS(INNER, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), ARGS(INNER, k, v))

/* ------------------------------------------------------------------ direct calls */
typedef enum { KIND_REAL, KIND_INTEGER, KIND_BOOLEAN } Kind;
typedef fmi2Status (*get_real_t)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);

static void *vr_list(const fmi2ValueReference vr[], size_t n)
{
    void *list = python.List_New((ptrdiff_t)n);
    for (size_t i = 0; list != NULL && i < n; i++) {
        void *item = python.Long_FromUnsignedLong(vr[i]);
        if (item == NULL || python.List_SetItem(list, (ptrdiff_t)i, item) != 0) {
            python.DecRef(list);
            list = NULL;
        }
    }
    return list;
}

/* End of a direct call, GIL held: release it, send what the slave logged, answer. The log goes
   out the way pythonfmu sends it (it drains the slave's queue after each call it forwards): one
   getReal of no variable through its binary, only when a message is queued. A Python exception
   (none should come: DriveSlave guards its entry points) is cleared and answered fmi2Error, not
   fmi2Fatal, and the instance stays usable. */
static fmi2Status direct_done(Context *ctx, int gil, int ok, fmi2Status answer, const char *call)
{
    if (!ok) python.Err_Clear();
    int queued = python.List_Size(ctx->direct[LOG_QUEUE]) > 0;
    python.GILState_Release(gil);
    if (queued) {
        static get_real_t drain = NULL;
        if (drain == NULL) drain = (get_real_t)sym("fmi2GetReal");
        fmi2ValueReference none = 0;
        fmi2Real unused = 0.0;
        if (drain != NULL) drain(ctx->component, &none, 0, &unused);
    }
    if (!ok) {
        char message[160];
        snprintf(message, sizeof(message), "%s: the slave raised or answered what is not a list of values", call);
        shim_log(ctx, fmi2Error, message);
        return fmi2Error;
    }
    return checked(ctx, answer);
}

static fmi2Status direct_get(Context *ctx, int entry, const fmi2ValueReference vr[], size_t n, void *out, Kind kind,
                             const char *call)
{
    int gil = python.GILState_Ensure();
    ctx->status = fmi2OK;
    void *vrs = vr_list(vr, n);
    void *values = vrs != NULL ? python.Object_CallFunctionObjArgs(ctx->direct[entry], vrs, NULL) : NULL;
    python.DecRef(vrs);
    int ok = values != NULL && python.List_Size(values) == (ptrdiff_t)n;
    for (size_t i = 0; ok && i < n; i++) {
        void *item = python.List_GetItem(values, (ptrdiff_t)i);
        if (kind == KIND_REAL) ((fmi2Real *)out)[i] = python.Float_AsDouble(item);
        else if (kind == KIND_INTEGER) ((fmi2Integer *)out)[i] = (fmi2Integer)python.Long_AsLong(item);
        else ((fmi2Boolean *)out)[i] = python.Object_IsTrue(item) > 0;
    }
    ok = ok && python.Err_Occurred() == NULL; /* a value that did not convert */
    python.DecRef(values);
    return direct_done(ctx, gil, ok, fmi2OK, call);
}

static fmi2Status direct_set(Context *ctx, int entry, const fmi2ValueReference vr[], size_t n, const void *in,
                             Kind kind, const char *call)
{
    int gil = python.GILState_Ensure();
    ctx->status = fmi2OK;
    void *vrs = vr_list(vr, n);
    void *values = vrs != NULL ? python.List_New((ptrdiff_t)n) : NULL;
    int ok = values != NULL;
    for (size_t i = 0; ok && i < n; i++) {
        void *item = kind == KIND_REAL      ? python.Float_FromDouble(((const fmi2Real *)in)[i])
                     : kind == KIND_INTEGER ? python.Long_FromLong(((const fmi2Integer *)in)[i])
                                       : python.Bool_FromLong(((const fmi2Boolean *)in)[i]);
        ok = item != NULL && python.List_SetItem(values, (ptrdiff_t)i, item) == 0;
    }
    void *result = ok ? python.Object_CallFunctionObjArgs(ctx->direct[entry], vrs, values, NULL) : NULL;
    ok = result != NULL;
    python.DecRef(result);
    python.DecRef(values);
    python.DecRef(vrs);
    return direct_done(ctx, gil, ok, fmi2OK, call);
}

/* Get and set: direct where the slave registered its entry points, else through pythonfmu. */
#define VALUES(name, type, entry, call_direct, kind)                                                                     \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n, type v[])                      \
    {                                                                                                               \
        static fmi2Status (*f)(fmi2Component, const fmi2ValueReference[], size_t, type[]) = NULL;                   \
        if (f == NULL) f = (fmi2Status(*)(fmi2Component, const fmi2ValueReference[], size_t, type[]))sym(#name);    \
        if (f == NULL || c == NULL) return fmi2Error;                                                               \
        Context *ctx = (Context *)c;                                                                                \
        if (n > 0 && (vr == NULL || v == NULL)) {                                                                   \
            shim_log(ctx, fmi2Error, #name ": the array of value references or of values is NULL");                 \
            return fmi2Error;                                                                                       \
        }                                                                                                           \
        keep_thread_state();                                                                                        \
        if (ctx->direct[entry] != NULL) return call_direct(ctx, entry, vr, n, v, kind, #name);                      \
        ctx->status = fmi2OK;                                                                                       \
        return checked(ctx, f(INNER, vr, n, v));                                                                    \
    }
VALUES(fmi2GetReal, fmi2Real, GET_REAL, direct_get, KIND_REAL)
VALUES(fmi2GetInteger, fmi2Integer, GET_INTEGER, direct_get, KIND_INTEGER)
VALUES(fmi2GetBoolean, fmi2Boolean, GET_BOOLEAN, direct_get, KIND_BOOLEAN)
VALUES(fmi2SetReal, const fmi2Real, SET_REAL, direct_set, KIND_REAL)
VALUES(fmi2SetInteger, const fmi2Integer, SET_INTEGER, direct_set, KIND_INTEGER)
VALUES(fmi2SetBoolean, const fmi2Boolean, SET_BOOLEAN, direct_set, KIND_BOOLEAN)

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    static fmi2Status (*f)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = NULL;
    if (f == NULL) f = (fmi2Status(*)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean))sym("fmi2DoStep");
    if (f == NULL || c == NULL) return fmi2Error;
    Context *ctx = (Context *)c;
    keep_thread_state();
    if (ctx->direct[DO_STEP] == NULL) {
        ctx->status = fmi2OK;
        return checked(ctx, f(INNER, t, h, noSetPrior));
    }
    int gil = python.GILState_Ensure();
    ctx->status = fmi2OK;
    void *ft = python.Float_FromDouble(t);
    void *fh = python.Float_FromDouble(h);
    void *result = ft != NULL && fh != NULL ? python.Object_CallFunctionObjArgs(ctx->direct[DO_STEP], ft, fh, NULL)
                                            : NULL;
    int stepped = result != NULL && python.Object_IsTrue(result) > 0;
    if (result != NULL) ctx->last_successful_time = stepped ? t + h : t; /* as pythonfmu's binary keeps it */
    python.DecRef(result);
    python.DecRef(fh);
    python.DecRef(ft);
    /* do_step answers False when it refused or failed (fmi2Discard; the status word makes it fmi2Error) */
    return direct_done(ctx, gil, result != NULL, stepped ? fmi2OK : fmi2Discard, "fmi2DoStep");
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{
    static fmi2Status (*f)(fmi2Component, const fmi2StatusKind, fmi2Real *) = NULL;
    if (f == NULL) f = (fmi2Status(*)(fmi2Component, const fmi2StatusKind, fmi2Real *))sym("fmi2GetRealStatus");
    if (f == NULL || c == NULL) return fmi2Error;
    Context *ctx = (Context *)c;
    if (ctx->direct[DO_STEP] != NULL && k == fmi2LastSuccessfulTime && v != NULL) {
        *v = ctx->last_successful_time; /* the direct doSteps keep it, not pythonfmu's binary */
        return fmi2OK;
    }
    return f(INNER, k, v);
}
