/*
 * The CPython an FMU of the project runs on: found, loaded and started by the FMU itself
 * (python_runtime.c), so that no host needs LD_PRELOAD, PYTHONHOME or PYTHONPATH.
 *
 * The shim (shim.c) calls python_start() before it loads pythonfmu's binary, whose Python
 * symbols then resolve against the interpreter started here, and reaches the few functions of
 * the Python C API it needs itself through `python` (no Python headers, no link to libpython:
 * one binary serves every supported version).
 */
#ifndef DRIVE_FMUS_PYTHON_RUNTIME_H
#define DRIVE_FMUS_PYTHON_RUNTIME_H

#include <stddef.h>

/* The versions the FMUs' binaries and Python code are tested with (README, "Run-time environment"). */
#define PYTHON_MINOR_MIN 11
#define PYTHON_MINOR_MAX 13

typedef struct {
    int (*IsInitialized)(void);
    void *(*GILState_GetThisThreadState)(void);
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    void *(*Eval_SaveThread)(void);
    void (*Eval_RestoreThread)(void *);
    void (*ThreadState_Clear)(void *);
    void (*ThreadState_DeleteCurrent)(void);
    void *(*MemoryView_FromMemory)(char *, ptrdiff_t, int);
    void *(*Object_CallMethod)(void *, const char *, const char *, ...);
    void *(*Import_AddModule)(const char *);
    void *(*Module_GetDict)(void *);
    int (*Dict_SetItemString)(void *, const char *, void *);
    void (*DecRef)(void *);
    void (*Err_Clear)(void);
    /* the shim's direct calls into the slave (shim.c, "Direct calls") */
    void *(*Dict_GetItemString)(void *, const char *);
    int (*Dict_DelItemString)(void *, const char *);
    void *(*Tuple_GetItem)(void *, ptrdiff_t);
    ptrdiff_t (*Tuple_Size)(void *);
    void *(*List_New)(ptrdiff_t);
    int (*List_SetItem)(void *, ptrdiff_t, void *);
    void *(*List_GetItem)(void *, ptrdiff_t);
    ptrdiff_t (*List_Size)(void *);
    void *(*Float_FromDouble)(double);
    double (*Float_AsDouble)(void *);
    void *(*Long_FromUnsignedLong)(unsigned long);
    void *(*Long_FromLong)(long);
    long (*Long_AsLong)(void *);
    void *(*Bool_FromLong)(long);
    int (*Object_IsTrue)(void *);
    void *(*Object_CallFunctionObjArgs)(void *, ...);
    void *(*Err_Occurred)(void);
    void (*IncRef)(void *);
    void *none; /* &_Py_NoneStruct */
    void *true_; /* &_Py_TrueStruct */
    int minor;  /* 3.<minor> */
    char origin[1024]; /* where it came from, for the log: "the process's Python", a path */
} python_api;

/* The interpreter, once python_start() succeeded (the shim reads it on every call). */
extern python_api python;

/*
 * Make sure a supported CPython runs in this process (thread-safe; cheap once it does).
 * `binary_dir` is the folder of the FMU's binary (binaries/<platform>/), whose ../../resources
 * may hold the record of the Python that built the FMU and, for a self-contained FMU, its own
 * interpreter. Returns 0, or -1 with one line for the user in `why` (what was tried, and how to
 * point the FMU at a Python).
 */
int python_start(const char *binary_dir, char *why, size_t why_size);

#endif
