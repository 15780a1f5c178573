/* The FMI 2.0 co-simulation entry points of a biped-cosim FMU: a thin C layer over Python.
 *
 * Every fmi2* function takes the GIL, calls one method of the instance's Python object
 * (biped_cosim.fmus.fmi2.FmiInstance, shipped in the FMU's resources) and returns the status that
 * method returned, after passing its log messages to the host's logger. All decisions (the state
 * machine, value checks, statuses) are made in Python; this file only converts arguments and
 * owns references. It never raises into the host: a Python exception that escapes the Python
 * side is printed, logged and returned as fmi2Error; the instance stays usable for
 * fmi2FreeInstance. Each Python object is released exactly once, in fmi2FreeInstance.
 *
 * The Python package to load is fixed at compile time (BIPED_FMU_PACKAGE, the FMU's uniquely
 * named package under resources/); the resources directory is found from this library's own
 * path (binaries/<platform>/<id>.so -> resources/), so the resource URI a host passes is only
 * checked, not parsed. The interpreter is the host's when the host is Python; otherwise it is
 * started here (and never finalised: FMUs may be unloaded in any order, from any thread).
 *
 * Types follow the FMI 2.0 standard headers (fmi2TypesPlatform.h, fmi2FunctionTypes.h).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <dlfcn.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifndef BIPED_FMU_PACKAGE
#error "compile with -DBIPED_FMU_PACKAGE=\"<package name>\""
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
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);
typedef struct {
    const fmi2CallbackLogger logger;
    const fmi2CallbackAllocateMemory allocateMemory;
    const fmi2CallbackFreeMemory freeMemory;
    const fmi2StepFinished stepFinished;
    const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))
#define INSTANCE_MAGIC 0xB1FEDC05u
#define STATE_MAGIC 0x57A7E5EDu

typedef struct {
    unsigned magic;
    PyObject *object;   /* the FmiInstance */
    PyObject *strings;  /* bytes returned by the last fmi2GetString, kept alive until the next */
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
    char *name;
} Instance;

typedef struct {
    unsigned magic;
    PyObject *data;     /* bytes */
} State;

/* -- the interpreter --------------------------------------------------------------------- */
static void ensure_python(void)
{
    static int started = 0;
    if (!Py_IsInitialized() && !started) {
        started = 1;
        Py_InitializeEx(0);
        PyEval_SaveThread(); /* release the GIL; every call below takes it */
    }
}

/* The resources directory: three levels above this library (binaries/<platform>/<id>.so). */
static int resources_directory(char *out, size_t size)
{
    Dl_info info;
    if (!dladdr((void *)&resources_directory, &info) || info.dli_fname == NULL) return 0;
    char path[4096];
    strncpy(path, info.dli_fname, sizeof path - 1);
    path[sizeof path - 1] = '\0';
    for (int level = 0; level < 3; ++level) {
        char *slash = strrchr(path, '/');
        if (slash == NULL) return 0;
        *slash = '\0';
    }
    if (snprintf(out, size, "%s/resources", path[0] ? path : "") >= (int)size) return 0;
    return 1;
}

/* -- logging ----------------------------------------------------------------------------- */
static void log_text(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment,
                     const char *name, fmi2Status status, const char *category, const char *text)
{
    if (logger == NULL) return;
    /* the logger's message is a printf format: double every '%' */
    size_t n = strlen(text), extra = 0;
    for (size_t i = 0; i < n; ++i) extra += text[i] == '%';
    char *escaped = malloc(n + extra + 1);
    if (escaped == NULL) return;
    char *p = escaped;
    for (size_t i = 0; i < n; ++i) {
        *p++ = text[i];
        if (text[i] == '%') *p++ = '%';
    }
    *p = '\0';
    logger(environment, name, status, category, escaped);
    free(escaped);
}

/* A Python exception that escaped the Python side: print it, log it; returns fmi2Error. */
static fmi2Status escaped_exception(Instance *c, const char *function)
{
    PyObject *type, *value, *traceback;
    PyErr_Fetch(&type, &value, &traceback);
    PyErr_NormalizeException(&type, &value, &traceback);
    const char *text = "unknown error";
    PyObject *repr = value ? PyObject_Str(value) : NULL;
    if (repr) text = PyUnicode_AsUTF8(repr);
    if (text == NULL) { PyErr_Clear(); text = "unprintable error"; }
    char message[2048];
    snprintf(message, sizeof message, "%s: internal error in the FMU's Python code: %s", function, text);
    if (c) log_text(c->logger, c->environment, c->name, fmi2Error, "logStatusError", message);
    else fprintf(stderr, "%s\n", message);
    Py_XDECREF(repr);
    PyErr_Restore(type, value, traceback);
    PyErr_Print(); /* the traceback, to stderr; clears the error */
    return fmi2Error;
}

/* Pass the log entries [(status, category, message), ...] to the host. */
static void forward_logs(Instance *c, PyObject *logs)
{
    if (logs == NULL || !PyList_Check(logs)) return;
    for (Py_ssize_t i = 0; i < PyList_GET_SIZE(logs); ++i) {
        PyObject *entry = PyList_GET_ITEM(logs, i);
        if (!PyTuple_Check(entry) || PyTuple_GET_SIZE(entry) != 3) continue;
        long status = PyLong_AsLong(PyTuple_GET_ITEM(entry, 0));
        const char *category = PyUnicode_AsUTF8(PyTuple_GET_ITEM(entry, 1));
        const char *message = PyUnicode_AsUTF8(PyTuple_GET_ITEM(entry, 2));
        if (PyErr_Occurred() || category == NULL || message == NULL) { PyErr_Clear(); continue; }
        log_text(c->logger, c->environment, c->name, (fmi2Status)status, category, message);
    }
}

/* Call c->object.<method>(*args) (args: a new reference or NULL), which returns
 * (status, value, logs). Returns the status; *value gets a new reference (or NULL). */
static fmi2Status call(Instance *c, const char *method, PyObject *args, PyObject **value)
{
    if (value) *value = NULL;
    if (args == NULL) return escaped_exception(c, method);
    PyObject *function = PyObject_GetAttrString(c->object, method);
    PyObject *result = function ? PyObject_Call(function, args, NULL) : NULL;
    Py_XDECREF(function);
    Py_DECREF(args);
    if (result == NULL) return escaped_exception(c, method);
    if (!PyTuple_Check(result) || PyTuple_GET_SIZE(result) != 3) {
        Py_DECREF(result);
        PyErr_SetString(PyExc_TypeError, "an FmiInstance method must return (status, value, logs)");
        return escaped_exception(c, method);
    }
    long status = PyLong_AsLong(PyTuple_GET_ITEM(result, 0));
    if (PyErr_Occurred()) { Py_DECREF(result); return escaped_exception(c, method); }
    forward_logs(c, PyTuple_GET_ITEM(result, 2));
    if (value) {
        *value = PyTuple_GET_ITEM(result, 1);
        Py_INCREF(*value);
    }
    Py_DECREF(result);
    return (fmi2Status)status;
}

static PyObject *vr_list(const fmi2ValueReference vr[], size_t nvr)
{
    if (nvr > 0 && vr == NULL) { PyErr_SetString(PyExc_ValueError, "vr is NULL"); return NULL; }
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; ++i) PyList_SET_ITEM(list, i, PyLong_FromUnsignedLong(vr[i]));
    return list;
}

#define CHECK_INSTANCE(c)                                                                   \
    Instance *self = (Instance *)(c);                                                       \
    if (self == NULL || self->magic != INSTANCE_MAGIC) return fmi2Error;                    \
    PyGILState_STATE gil = PyGILState_Ensure();                                             \
    fmi2Status status;

#define DONE  PyGILState_Release(gil); return status;

/* -- inquiry and life cycle ---------------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment environment = functions ? functions->componentEnvironment : NULL;
    const char *name = instanceName ? instanceName : "";
    char resources[4096];
    if (!resources_directory(resources, sizeof resources)) {
        log_text(logger, environment, name, fmi2Error, "logStatusError",
                 "fmi2Instantiate: cannot locate the FMU's resources directory from its binary");
        return NULL;
    }
    ensure_python();
    PyGILState_STATE gil = PyGILState_Ensure();
    Instance *c = calloc(1, sizeof(Instance));
    if (c == NULL) { PyGILState_Release(gil); return NULL; }
    c->magic = INSTANCE_MAGIC;
    c->logger = logger;
    c->environment = environment;
    c->name = strdup(name);
    PyObject *entry = NULL, *object = NULL;
    /* the package under resources/, imported under its unique name without touching sys.path */
    static const char *boot =
        "def boot(name, resources):\n"
        "    import importlib.util, os, sys\n"
        "    package_dir = os.path.join(resources, name)\n"
        "    module = sys.modules.get(name)\n"
        "    if module is None:\n"
        "        spec = importlib.util.spec_from_file_location(\n"
        "            name, os.path.join(package_dir, '__init__.py'),\n"
        "            submodule_search_locations=[package_dir])\n"
        "        module = importlib.util.module_from_spec(spec)\n"
        "        sys.modules[name] = module\n"
        "        try:\n"
        "            spec.loader.exec_module(module)\n"
        "        except BaseException:\n"
        "            del sys.modules[name]\n"
        "            raise\n"
        "    else:\n"
        "        # another copy of the same FMU, extracted elsewhere (the first may be deleted)\n"
        "        module.__path__[:] = [package_dir] + [p for p in module.__path__\n"
        "                                             if p != package_dir and os.path.isdir(p)]\n"
        "    return importlib.import_module(name + '.fmus.fmi2')\n";
    PyObject *globals = PyDict_New();
    if (globals && PyDict_SetItemString(globals, "__builtins__", PyEval_GetBuiltins()) == 0) {
        PyObject *run = PyRun_String(boot, Py_file_input, globals, globals);
        Py_XDECREF(run);
        PyObject *function = run ? PyDict_GetItemString(globals, "boot") : NULL;
        entry = function ? PyObject_CallFunction(function, "ss", BIPED_FMU_PACKAGE, resources) : NULL;
    }
    Py_XDECREF(globals);
    if (entry == NULL) {
        escaped_exception(c, "fmi2Instantiate (loading the FMU's Python package)");
        goto fail;
    }
    {
        PyObject *args = Py_BuildValue("(sisssii)", name, (int)fmuType, fmuGUID ? fmuGUID : "",
                                       fmuResourceLocation ? fmuResourceLocation : "", resources,
                                       (int)visible, (int)loggingOn);
        PyObject *function = PyObject_GetAttrString(entry, "instantiate");
        PyObject *result = (function && args) ? PyObject_Call(function, args, NULL) : NULL;
        Py_XDECREF(function);
        Py_XDECREF(args);
        if (result == NULL) { escaped_exception(c, "fmi2Instantiate"); goto fail; }
        if (PyTuple_Check(result) && PyTuple_GET_SIZE(result) == 3) {
            forward_logs(c, PyTuple_GET_ITEM(result, 2));
            long status = PyLong_AsLong(PyTuple_GET_ITEM(result, 0));
            PyErr_Clear();
            if (status <= fmi2Warning && PyTuple_GET_ITEM(result, 1) != Py_None) {
                object = PyTuple_GET_ITEM(result, 1);
                Py_INCREF(object);
            }
        }
        Py_DECREF(result);
    }
    if (object == NULL) goto fail;
    Py_DECREF(entry);
    c->object = object;
    PyGILState_Release(gil);
    return c;
fail:
    Py_XDECREF(entry);
    c->magic = 0;
    free(c->name);
    free(c);
    PyGILState_Release(gil);
    return NULL;
}

EXPORT void fmi2FreeInstance(fmi2Component component)
{
    Instance *c = (Instance *)component;
    if (c == NULL || c->magic != INSTANCE_MAGIC) return;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *ignored = NULL;
    call(c, "free_instance", PyTuple_New(0), &ignored);
    Py_XDECREF(ignored);
    c->magic = 0;
    Py_CLEAR(c->object);
    Py_CLEAR(c->strings);
    PyGILState_Release(gil);
    free(c->name);
    free(c);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    CHECK_INSTANCE(c)
    PyObject *list = PyList_New(0);
    for (size_t i = 0; list && categories && i < nCategories; ++i) {
        PyObject *item = PyUnicode_FromString(categories[i] ? categories[i] : "");
        if (item) { PyList_Append(list, item); Py_DECREF(item); }
    }
    status = call(self, "set_debug_logging", list ? Py_BuildValue("(iN)", (int)loggingOn, list) : NULL, NULL);
    DONE
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                      fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CHECK_INSTANCE(c)
    /* the format follows the argument order: (toleranceDefined, tolerance, startTime,
     * stopTimeDefined, stopTime) = (int, double, double, int, double) */
    status = call(self, "setup_experiment",
                  Py_BuildValue("(iddid)", (int)toleranceDefined, tolerance, startTime,
                                (int)stopTimeDefined, stopTime), NULL);
    DONE
}

#define SIMPLE(fname, method)                                                                \
    EXPORT fmi2Status fname(fmi2Component c)                                                \
    {                                                                                       \
        CHECK_INSTANCE(c)                                                                   \
        status = call(self, method, PyTuple_New(0), NULL);                                  \
        DONE                                                                                \
    }

SIMPLE(fmi2EnterInitializationMode, "enter_initialization_mode")
SIMPLE(fmi2ExitInitializationMode, "exit_initialization_mode")
SIMPLE(fmi2Terminate, "terminate")
SIMPLE(fmi2Reset, "reset")
SIMPLE(fmi2CancelStep, "cancel_step")

/* -- getting and setting values ------------------------------------------------------------ */
static fmi2Status get_values(Instance *self, const char *kind, const fmi2ValueReference vr[],
                             size_t nvr, void *out)
{
    PyObject *values = NULL;
    PyObject *vrs = vr_list(vr, nvr);
    fmi2Status status = call(self, "get", vrs ? Py_BuildValue("(sN)", kind, vrs) : NULL, &values);
    if (status > fmi2Warning) { Py_XDECREF(values); return status; }
    if (values == NULL || !PyList_Check(values) || (size_t)PyList_GET_SIZE(values) != nvr
        || (nvr > 0 && out == NULL)) {
        Py_XDECREF(values);
        PyErr_SetString(PyExc_ValueError, "get: wrong number of values (or a NULL value array)");
        return escaped_exception(self, "fmi2Get");
    }
    if (kind[0] == 'S') {
        Py_CLEAR(self->strings);
        self->strings = PyList_New(0);
    }
    for (size_t i = 0; i < nvr; ++i) {
        PyObject *item = PyList_GET_ITEM(values, i);
        switch (kind[0]) {
        case 'R': ((fmi2Real *)out)[i] = PyFloat_AsDouble(item); break;
        case 'I': ((fmi2Integer *)out)[i] = (fmi2Integer)PyLong_AsLong(item); break;
        case 'B': ((fmi2Boolean *)out)[i] = PyObject_IsTrue(item) ? 1 : 0; break;
        default: {
            PyObject *bytes = PyUnicode_AsUTF8String(item);
            if (bytes && self->strings) { PyList_Append(self->strings, bytes); Py_DECREF(bytes); }
            ((fmi2String *)out)[i] = bytes ? PyBytes_AS_STRING(bytes) : "";
        }
        }
    }
    Py_DECREF(values);
    if (PyErr_Occurred()) return escaped_exception(self, "fmi2Get");
    return status;
}

static PyObject *value_list(const char *kind, const void *values, size_t nvr)
{
    if (nvr > 0 && values == NULL) { PyErr_SetString(PyExc_ValueError, "value is NULL"); return NULL; }
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; ++i) {
        PyObject *item;
        switch (kind[0]) {
        case 'R': item = PyFloat_FromDouble(((const fmi2Real *)values)[i]); break;
        case 'I': item = PyLong_FromLong(((const fmi2Integer *)values)[i]); break;
        case 'B': item = PyLong_FromLong(((const fmi2Boolean *)values)[i]); break;
        default: {
            fmi2String s = ((const fmi2String *)values)[i];
            item = s ? PyUnicode_DecodeUTF8(s, (Py_ssize_t)strlen(s), "replace") : (Py_INCREF(Py_None), Py_None);
        }
        }
        if (item == NULL) { Py_DECREF(list); return NULL; }
        PyList_SET_ITEM(list, i, item);
    }
    return list;
}

static fmi2Status set_values(Instance *self, const char *kind, const fmi2ValueReference vr[],
                             size_t nvr, const void *values)
{
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *list = vrs ? value_list(kind, values, nvr) : NULL;
    if (list == NULL) Py_CLEAR(vrs);
    return call(self, "set", vrs ? Py_BuildValue("(sNN)", kind, vrs, list) : NULL, NULL);
}

#define GETTER(fname, ctype, kind)                                                           \
    EXPORT fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, ctype value[]) \
    {                                                                                       \
        CHECK_INSTANCE(c)                                                                   \
        status = get_values(self, kind, vr, nvr, value);                                    \
        DONE                                                                                \
    }
#define SETTER(fname, ctype, kind)                                                           \
    EXPORT fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const ctype value[]) \
    {                                                                                       \
        CHECK_INSTANCE(c)                                                                   \
        status = set_values(self, kind, vr, nvr, value);                                    \
        DONE                                                                                \
    }

GETTER(fmi2GetReal, fmi2Real, "Real")
GETTER(fmi2GetInteger, fmi2Integer, "Integer")
GETTER(fmi2GetBoolean, fmi2Boolean, "Boolean")
GETTER(fmi2GetString, fmi2String, "String")
SETTER(fmi2SetReal, fmi2Real, "Real")
SETTER(fmi2SetInteger, fmi2Integer, "Integer")
SETTER(fmi2SetBoolean, fmi2Boolean, "Boolean")
SETTER(fmi2SetString, fmi2String, "String")

/* -- FMU state ------------------------------------------------------------------------------ */
static State *as_state(fmi2FMUstate state)
{
    State *s = (State *)state;
    return (s != NULL && s->magic == STATE_MAGIC) ? s : NULL;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c)
    PyObject *data = NULL;
    if (FMUstate == NULL) {
        status = call(self, "refuse", Py_BuildValue("(s)", "fmi2GetFMUstate: FMUstate is NULL"), NULL);
        DONE
    }
    status = call(self, "get_fmu_state", PyTuple_New(0), &data);
    if (status <= fmi2Warning && data != NULL && PyBytes_Check(data)) {
        State *s = as_state(*FMUstate);
        if (s == NULL) {
            s = calloc(1, sizeof(State));
            if (s == NULL) { Py_DECREF(data); status = fmi2Error; DONE }
            s->magic = STATE_MAGIC;
            *FMUstate = s;
        }
        Py_XSETREF(s->data, data);
        data = NULL;
    } else if (status <= fmi2Warning) {
        status = fmi2Error;
    }
    Py_XDECREF(data);
    DONE
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    CHECK_INSTANCE(c)
    State *s = as_state(FMUstate);
    if (s == NULL || s->data == NULL) {
        status = call(self, "refuse", Py_BuildValue("(s)", "fmi2SetFMUstate: not an FMU state of this FMU (NULL or freed)"), NULL);
        DONE
    }
    Py_INCREF(s->data);
    status = call(self, "set_fmu_state", Py_BuildValue("(N)", s->data), NULL);
    DONE
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c)
    if (FMUstate == NULL || *FMUstate == NULL) { status = fmi2OK; DONE }
    State *s = as_state(*FMUstate);
    if (s == NULL) {
        status = call(self, "refuse", Py_BuildValue("(s)", "fmi2FreeFMUstate: not an FMU state of this FMU"), NULL);
        DONE
    }
    s->magic = 0;
    Py_CLEAR(s->data);
    free(s);
    *FMUstate = NULL;
    status = fmi2OK;
    DONE
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    CHECK_INSTANCE(c)
    State *s = as_state(FMUstate);
    if (s == NULL || s->data == NULL || size == NULL) {
        status = call(self, "refuse", Py_BuildValue("(s)", "fmi2SerializedFMUstateSize: not an FMU state of this FMU, or size is NULL"), NULL);
        DONE
    }
    *size = (size_t)PyBytes_GET_SIZE(s->data);
    status = fmi2OK;
    DONE
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    CHECK_INSTANCE(c)
    State *s = as_state(FMUstate);
    if (s == NULL || s->data == NULL || serializedState == NULL || size < (size_t)PyBytes_GET_SIZE(s->data)) {
        status = call(self, "refuse", Py_BuildValue("(s)", "fmi2SerializeFMUstate: not an FMU state of this FMU, or the buffer is NULL or too small"), NULL);
        DONE
    }
    memcpy(serializedState, PyBytes_AS_STRING(s->data), (size_t)PyBytes_GET_SIZE(s->data));
    status = fmi2OK;
    DONE
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c)
    if (FMUstate == NULL || (serializedState == NULL && size > 0)) {
        status = call(self, "refuse", Py_BuildValue("(s)", "fmi2DeSerializeFMUstate: NULL argument"), NULL);
        DONE
    }
    PyObject *data = PyBytes_FromStringAndSize(serializedState, (Py_ssize_t)size);
    PyObject *checked = NULL;
    status = data ? call(self, "check_fmu_state", Py_BuildValue("(O)", data), &checked) : fmi2Error;
    Py_XDECREF(checked);
    if (status <= fmi2Warning) {
        State *s = as_state(*FMUstate);
        if (s == NULL) {
            s = calloc(1, sizeof(State));
            if (s == NULL) { Py_XDECREF(data); status = fmi2Error; DONE }
            s->magic = STATE_MAGIC;
            *FMUstate = s;
        }
        Py_XSETREF(s->data, data);
        data = NULL;
    }
    Py_XDECREF(data);
    DONE
}

/* -- directional derivatives and input derivatives: not provided ----------------------------- */
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    CHECK_INSTANCE(c)
    status = call(self, "refuse", Py_BuildValue("(s)", "fmi2GetDirectionalDerivative is not provided (providesDirectionalDerivative=false)"), NULL);
    DONE
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    CHECK_INSTANCE(c)
    status = call(self, "refuse", Py_BuildValue("(s)", "fmi2SetRealInputDerivatives is not provided (canInterpolateInputs=false)"), NULL);
    DONE
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                               const fmi2Integer order[], fmi2Real value[])
{
    CHECK_INSTANCE(c)
    status = call(self, "refuse", Py_BuildValue("(s)", "fmi2GetRealOutputDerivatives is not provided (maxOutputDerivativeOrder=0)"), NULL);
    DONE
}

/* -- stepping and status -------------------------------------------------------------------- */
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    CHECK_INSTANCE(c)
    status = call(self, "do_step", Py_BuildValue("(ddi)", currentCommunicationPoint,
                                                 communicationStepSize,
                                                 (int)noSetFMUStatePriorToCurrentPoint), NULL);
    DONE
}

static fmi2Status status_query(Instance *self, const char *kind, int which, PyObject **value)
{
    return call(self, "get_status", Py_BuildValue("(si)", kind, which), value);
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    CHECK_INSTANCE(c)
    PyObject *v = NULL;
    status = status_query(self, "Status", (int)s, &v);
    if (status <= fmi2Warning && value && v && PyLong_Check(v)) *value = (fmi2Status)PyLong_AsLong(v);
    Py_XDECREF(v);
    DONE
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    CHECK_INSTANCE(c)
    PyObject *v = NULL;
    status = status_query(self, "Real", (int)s, &v);
    if (status <= fmi2Warning && value && v && PyFloat_Check(v)) *value = PyFloat_AsDouble(v);
    Py_XDECREF(v);
    DONE
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    CHECK_INSTANCE(c)
    PyObject *v = NULL;
    status = status_query(self, "Integer", (int)s, &v);
    if (status <= fmi2Warning && value && v && PyLong_Check(v)) *value = (fmi2Integer)PyLong_AsLong(v);
    Py_XDECREF(v);
    DONE
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    CHECK_INSTANCE(c)
    PyObject *v = NULL;
    status = status_query(self, "Boolean", (int)s, &v);
    if (status <= fmi2Warning && value && v) *value = PyObject_IsTrue(v) ? 1 : 0;
    Py_XDECREF(v);
    DONE
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    CHECK_INSTANCE(c)
    PyObject *v = NULL;
    status = status_query(self, "String", (int)s, &v);
    if (status <= fmi2Warning && value && v && PyUnicode_Check(v)) {
        PyObject *bytes = PyUnicode_AsUTF8String(v);
        Py_CLEAR(self->strings);
        self->strings = PyList_New(0);
        if (bytes && self->strings) { PyList_Append(self->strings, bytes); *value = PyBytes_AS_STRING(bytes); }
        Py_XDECREF(bytes);
    }
    Py_XDECREF(v);
    DONE
}
