/*
 * FMI 2.0 status shim for pythonfmu FMUs: the FMU's linux64 binary. It exports the FMI 2.0 API and
 * forwards every call to pythonfmu 0.7's own binary, shipped next to it as libpythonfmu-export.so.
 * The host's fmi2Component is this shim's Context; pythonfmu's component is inside it.
 *
 * Status. pythonfmu's binary can only answer fmi2OK, fmi2Discard (do_step returned False) or
 * fmi2Fatal (a Python exception). FMI asks for fmi2Error on a bad parameter or input. Each Context
 * holds a status word; right after fmi2Instantiate (and fmi2Reset, which makes a new Python object)
 * the shim gives its address to the Python slave once, through fmi2SetString on the reserved value
 * reference STATUS_WORD_VR (not in the modelDescription). The slave (fmu_common/slave.py,
 * DriveSlave.error) writes the worst status it logged there; the shim clears the word before
 * forwarding a call and returns the worse of it and the binary's status. No extra Python crossing.
 *
 * Exceptions. After a Python exception pythonfmu releases the instance's Python objects (and
 * answers fmi2Fatal), then releases them again at fmi2FreeInstance: a double Py_DECREF, freed
 * objects still referenced, heap corruption later (valgrind: invalid reads in the garbage
 * collector). So no exception may leave the slave's methods: DriveSlave guards them. What the shim
 * adds: a state deserialized to None (the slave could not read the bytes), a serialized size of 0
 * (the slave could not write them) and NULL FMU states (pythonfmu would dereference them, or raise
 * inside its binary) are refused with fmi2Error.
 *
 * Logging. pythonfmu's binary drops every message unless the host enabled debug logging. Errors
 * and warnings must reach the host whatever loggingOn says, so the shim instantiates the binary
 * with logging on and filters in its own logger: status >= fmi2Warning always passes, the rest
 * only while the host has logging on.
 *
 * Thread states. pythonfmu wraps each call in PyGILState_Ensure/Release. In a host thread that has
 * no Python thread state (every C or C++ host; libcosim's worker threads) that creates and deletes
 * a thread state and its frame stack on every call (strace: one mmap/munmap pair per crossing;
 * two per FMI call with the extra status crossing this shim made before it had a status word).
 * The first time such a thread calls in after Python is initialized, the shim creates one state
 * for it (Ensure) and releases the GIL while keeping it (PyEval_SaveThread): the state's gilstate
 * counter stays >= 1, so pythonfmu's Ensure/Release only take and release the GIL. The state is
 * deleted when the thread exits (pthread key destructor). A thread that already has a state
 * (a Python host, e.g. FMPy through ctypes, or one kept by another FMU) is left alone. The Python
 * C API is looked up with dlsym(RTLD_DEFAULT): the shim does not link libpython (C hosts preload
 * it, as pythonfmu's binary needs).
 *
 * Exit. pythonfmu keeps its Python state in a static std::shared_ptr, and resets it in its unload
 * hook (__attribute__((destructor)) -> finalizePythonInterpreter). Its binary is never unloaded
 * (glibc marks it NODELETE for its C++ "unique" symbols), so that hook runs only at exit, from
 * _dl_fini, after the exit handlers have already destroyed the shared_ptr (C++ static destructor,
 * __cxa_atexit): its control block is released a second time, a 128-byte block freed earlier
 * (valgrind: invalid read in finalizePythonInterpreter) that may belong to someone else by then
 * ("corrupted double-linked list" aborts at exit). Instances hold no reference to that state
 * (createInstance stores it in its fmu_data after the instance took its copy), so nothing the shim
 * keeps alive helps (the "parked instance" of the shim's earlier version did not). Instead,
 * right after loading the binary, the shim registers the binary's own finalizePythonInterpreter as
 * an exit handler: registered after the static destructor, it runs before it and empties the
 * shared_ptr, so the destructor and the unload hook both find it empty. The binary is loaded with
 * RTLD_NODELETE (what glibc does anyway), so that handler's code is there at exit whether or not
 * the host unloaded this shim.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

#define EXPORT __attribute__((visibility("default")))
/* Must match fmu_common.slave.STATUS_WORD_VR. */
static const fmi2ValueReference STATUS_WORD_VR = 2147480001u;

/* ------------------------------------------------------------------ loading pythonfmu's binary */
static void *inner = NULL;
static char load_error[512] = "not loaded";

/* The few Python C API functions the shim needs (see "Thread states"). */
typedef enum { PyGILState_LOCKED, PyGILState_UNLOCKED } PyGILState_STATE;
static struct {
    int (*IsInitialized)(void);
    void *(*GetThisThreadState)(void);
    PyGILState_STATE (*Ensure)(void);
    void (*Release)(PyGILState_STATE);
    void *(*SaveThread)(void);
    void (*RestoreThread)(void *);
    void *none; /* &_Py_NoneStruct */
} py;
static pthread_key_t thread_state_key;
static int have_thread_state_key = 0;

extern int __cxa_atexit(void (*func)(void *), void *arg, void *dso_handle);

static void release_thread_state(void *tstate)
{
    /* The thread exits: take its state back, and let the last Release delete it. */
    if (py.IsInitialized()) {
        py.RestoreThread(tstate);
        py.Release(PyGILState_UNLOCKED);
    }
}

static void load(void)
{
    Dl_info info;
    char path[4096];
    if (dladdr((void *)&load, &info) == 0 || info.dli_fname == NULL || strlen(info.dli_fname) >= sizeof(path) - 32) {
        snprintf(load_error, sizeof(load_error), "cannot find the path of the FMU binary");
        return;
    }
    strcpy(path, info.dli_fname);
    char *slash = strrchr(path, '/');
    strcpy(slash ? slash + 1 : path, "libpythonfmu-export.so");

    void *already = dlopen(path, RTLD_NOW | RTLD_NOLOAD); /* loaded by an earlier copy of this shim */
    if (already != NULL) dlclose(already);
    inner = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (inner == NULL) {
        snprintf(load_error, sizeof(load_error), "%s", dlerror());
        return;
    }
    void (*finalize)(void) = (void (*)(void))dlsym(inner, "finalizePythonInterpreter");
    if (already == NULL && finalize != NULL) {
        /* See "Exit". dso_handle NULL: run at exit only. The handler takes no argument; calling it
           with one is harmless in the x86-64 ABI. */
        __cxa_atexit((void (*)(void *))finalize, NULL, NULL);
    }

    py.IsInitialized = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    py.GetThisThreadState = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyGILState_GetThisThreadState");
    py.Ensure = (PyGILState_STATE(*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    py.Release = (void (*)(PyGILState_STATE))dlsym(RTLD_DEFAULT, "PyGILState_Release");
    py.SaveThread = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    py.RestoreThread = (void (*)(void *))dlsym(RTLD_DEFAULT, "PyEval_RestoreThread");
    py.none = dlsym(RTLD_DEFAULT, "_Py_NoneStruct");
    if (py.IsInitialized && py.GetThisThreadState && py.Ensure && py.Release && py.SaveThread && py.RestoreThread) {
        have_thread_state_key = pthread_key_create(&thread_state_key, release_thread_state) == 0;
    }
}

static void *sym(const char *name)
{
    static pthread_once_t once = PTHREAD_ONCE_INIT;
    pthread_once(&once, load);
    return inner ? dlsym(inner, name) : NULL;
}

__attribute__((destructor)) static void unload(void)
{
    /* A thread exiting after this shim is gone must not call release_thread_state: its state is
       then left to the interpreter. pythonfmu's binary stays loaded (see "Exit"). */
    if (have_thread_state_key) pthread_key_delete(thread_state_key);
}

static __thread int thread_checked = 0;

/* See "Thread states". Called before each forwarded call: after the first, one TLS read. */
static inline void keep_thread_state(void)
{
    if (thread_checked || !have_thread_state_key || !py.IsInitialized()) return;
    thread_checked = 1;
    if (py.GetThisThreadState() != NULL) return; /* Python's own thread, or kept already */
    py.Ensure();                                  /* a new state, gilstate counter 1, GIL held */
    pthread_setspecific(thread_state_key, py.SaveThread()); /* GIL released, state kept */
}

/* ------------------------------------------------------------------ instances */
typedef struct Context {
    fmi2Component component; /* pythonfmu's */
    int status;              /* worst status the Python slave recorded during the current call */
    int logging_on;
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    char name[256];
} Context;

#define INNER (((Context *)c)->component)
#define ARGS(...) __VA_ARGS__

/* The shim's own messages (no '%' in them: passed as the format, see filtered_logger). */
static void shim_log(Context *ctx, fmi2Status status, const char *message)
{
    if (ctx->host.logger != NULL) {
        ctx->host.logger(ctx->host.componentEnvironment, ctx->name, status,
                         status == fmi2Warning ? "logStatusWarning" : "logStatusError", message);
    }
}

static void filtered_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                            fmi2String message, ...)
{
    Context *ctx = (Context *)env;
    if (ctx == NULL || ctx->host.logger == NULL) return;
    if (status < fmi2Warning && !ctx->logging_on) return;
    char buffer[4096], escaped[8192];
    va_list args;
    va_start(args, message);
    vsnprintf(buffer, sizeof(buffer), message, args);
    va_end(args);
    /* Pass the text as the format with '%' doubled and no arguments: right for printf-style
       host loggers and readable for hosts that take the message as it is (ctypes callbacks). */
    size_t j = 0;
    for (size_t i = 0; buffer[i] != '\0' && j + 2 < sizeof(escaped); i++) {
        if (buffer[i] == '%') escaped[j++] = '%';
        escaped[j++] = buffer[i];
    }
    escaped[j] = '\0';
    ctx->host.logger(ctx->host.componentEnvironment, name, status, category, escaped);
}

/* Give the Python slave the address of this instance's status word (see "Status"). */
static void bind_status_word(Context *ctx)
{
    typedef fmi2Status (*set_t)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2String *);
    set_t set = (set_t)sym("fmi2SetString");
    char address[32];
    fmi2String value = address;
    snprintf(address, sizeof(address), "%p", (void *)&ctx->status);
    if (set == NULL || set(ctx->component, &STATUS_WORD_VR, 1, &value) != fmi2OK) {
        shim_log(ctx, fmi2Warning, "status shim: the slave did not take its status word; errors may read as OK");
    }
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
    inst_t f = (inst_t)sym("fmi2Instantiate");
    if (functions == NULL) return NULL;
    if (f == NULL) {
        if (functions->logger != NULL) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Fatal, "logStatusFatal",
                              "cannot load libpythonfmu-export.so next to the FMU binary: %s", load_error);
        }
        return NULL;
    }
    Context *ctx = (Context *)calloc(1, sizeof(Context));
    if (ctx == NULL) return NULL;
    snprintf(ctx->name, sizeof(ctx->name), "%s", instanceName ? instanceName : "");
    ctx->host = *functions;
    ctx->mine = *functions;
    ctx->mine.logger = filtered_logger;
    ctx->mine.stepFinished = NULL; /* no asynchronous doStep */
    ctx->mine.componentEnvironment = ctx;
    ctx->logging_on = loggingOn;
    ctx->component = f(instanceName, fmuType, fmuGUID, fmuResourceLocation, &ctx->mine, visible, 1);
    if (ctx->component == NULL) {
        free(ctx);
        return NULL;
    }
    keep_thread_state(); /* Python is initialized now */
    bind_status_word(ctx);
    return ctx;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    void (*f)(fmi2Component) = (void (*)(fmi2Component))sym("fmi2FreeInstance");
    if (f == NULL || c == NULL) return;
    keep_thread_state();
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
    if (s <= fmi2Warning && *state != NULL && *state == py.none) {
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
FORWARD_CHECKED(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
                ARGS(INNER, vr, n, v))
FORWARD_CHECKED_IF(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), ARGS(INNER, s), s != NULL)
FORWARD_CHECKED_IF(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), ARGS(INNER, s), s != NULL)
FORWARD_CHECKED_IF(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), ARGS(INNER, s), s != NULL)
FORWARD_CHECKED_IF(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),
                   ARGS(INNER, s, b, n), s != NULL && (b != NULL || n == 0))
FORWARD_CHECKED(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior),
                ARGS(INNER, t, h, noSetPrior))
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
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), ARGS(INNER, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), ARGS(INNER, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), ARGS(INNER, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), ARGS(INNER, k, v))
