/* fmi2_python_slave.c: a generic FMI 2.0 co-simulation binary that hosts a pythonfmu Fmi2Slave.
 *
 * The binary links CPython statically (Debian's libpython3.X-pic.a) with every symbol of it hidden,
 * so it needs no Python on the importing machine and never touches a host process's own Python.
 * What it runs comes from the FMU's resources directory:
 *
 *   resources/fmi2python.cfg    key = value lines: module, class, guid, stdlib
 *   resources/<stdlib>          the standard-library subset the slave imports (a zip)
 *   resources/<module>.py ...   the slave module and what it imports
 *
 * One interpreter per loaded copy of this library (started by the first fmi2Instantiate, from an
 * isolated PyConfig, never finalized: the library is linked -z nodelete), one slave object per
 * instance. Every FMI call checks the FMI 2.0 state machine and its arguments before the slave
 * sees it, so the slave only implements the model. A Python exception is fmi2Error for that
 * instance (never fmi2Fatal: other instances are unaffected), logged with its traceback.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <time.h>

#include "fmi2/fmi2Functions.h"

/* libexpat.a (Debian 12, linked in for pyexpat) seeds its hash salt with arc4random_buf, which
 * glibc has only since 2.36. This hidden definition binds that reference inside the binary, so
 * the binary needs no glibc newer than 2.35 (Ubuntu 22.04). */
void arc4random_buf(void *buf, size_t n) {
    unsigned char *p = buf;
    while (n > 0) {
        ssize_t got = getrandom(p, n, 0);
        if (got < 0 && errno == EINTR) continue;
        if (got <= 0) { /* no getrandom (kernel < 3.17): a salt from the clock is still a salt */
            for (size_t i = 0; i < n; i++) p[i] = (unsigned char)(clock() ^ (uintptr_t)p ^ (i * 131u));
            return;
        }
        p += got;
        n -= (size_t)got;
    }
}

/* ---- FMI 2.0 co-simulation states (FMI 2.0.2, section 4.2.4) ------------------------------ */

typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED, N_MODES } Mode;
static const char *const MODE_NAMES[N_MODES] = {"instantiated", "initialization mode", "step mode", "terminated"};

/* Variable kinds, as pythonfmu's enums number them. */
enum { CAUS_PARAMETER, CAUS_CALCULATED_PARAMETER, CAUS_INPUT, CAUS_OUTPUT, CAUS_LOCAL, CAUS_INDEPENDENT };
enum { VARI_CONSTANT, VARI_FIXED, VARI_TUNABLE, VARI_DISCRETE, VARI_CONTINUOUS };
enum { INIT_EXACT, INIT_APPROX, INIT_CALCULATED, INIT_NONE };
typedef enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING, N_TYPES, T_NONE = -1 } VarType;
static const char *const TYPE_NAMES[N_TYPES] = {"Real", "Integer", "Boolean", "String"};
static const char *const GETTERS[N_TYPES] = {"get_real", "get_integer", "get_boolean", "get_string"};
static const char *const SETTERS[N_TYPES] = {"set_real", "set_integer", "set_boolean", "set_string"};

typedef struct {
    signed char type; /* VarType, T_NONE for an unused value reference */
    signed char causality, variability, initial;
    const char *name; /* UTF-8, owned by the instance */
} VarInfo;

/* The Python list last passed for a request: the same value references give the same list. */
typedef struct {
    size_t n;
    fmi2ValueReference *vrs;
    PyObject *list;
} VrCache;

#define STATUS_CATEGORIES 5
static const char *const STATUS_CATEGORY[STATUS_CATEGORIES] = {
    "logAll", "logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal"};
#define MAX_CATEGORIES 64

#define INSTANCE_MAGIC 0x46324D49u /* "IM2F" */
#define STATE_MAGIC 0x53324D49u

typedef struct State State;

typedef struct {
    uint32_t magic;
    char *name;
    fmi2CallbackFunctions cb;
    char *resources;
    int visible;
    Mode mode;
    double time_s;
    /* fmi2SetupExperiment's stopTime: fmi2DoStep past it is fmi2Error (FMI 2.0, 2.1.6). Part of
     * the experiment, not of an FMU state: fmi2SetFMUstate keeps it, fmi2Reset clears it. */
    int stop_defined;
    double stop_time;
    /* logging: categories declared by the slave class, each switched by fmi2SetDebugLogging */
    int n_categories;
    char *categories[MAX_CATEGORIES];
    unsigned char enabled[MAX_CATEGORIES];
    /* variables, indexed by value reference */
    size_t n_vars;
    VarInfo *vars;
    /* the slave and its cached bound methods */
    PyObject *slave, *log_queue;
    PyObject *get[N_TYPES], *set[N_TYPES];
    PyObject *setup_experiment, *enter_init, *exit_init, *do_step, *terminate;
    PyObject *get_state, *set_state, *state_to_bytes, *state_from_bytes;
    VrCache get_cache[N_TYPES], set_cache[N_TYPES];
    PyObject *strings; /* keeps the values of the last fmi2GetString alive */
    State *states;     /* the FMU states made by this instance, freed with it */
} Instance;

struct State {
    uint32_t magic;
    Mode mode;
    double time_s;
    PyObject *slave_state;
    PyObject *bytes; /* the slave's serialization, cached by fmi2SerializedFMUstateSize */
    Instance *owner;
    State *prev, *next;
};

static void release_state(State *st);

/* ---- the embedded interpreter (one per loaded copy of this library) ------------------------ */

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_python = 0; /* 0 = not started, 1 = running, -1 = failed to start */
static char *g_resources = NULL;
static dev_t g_resources_dev; /* the identity of that directory: one directory has many spellings */
static ino_t g_resources_ino;
static char g_python_error[1024];

/* Each host thread's Python thread state lives from its first FMI call until the thread ends.
 * PyGILState_Ensure alone, in a thread without one (every host thread but the one that started
 * the interpreter), creates a thread state and PyGILState_Release deletes it again: a cold thread
 * state and its frame stack in every call, which made an fmi2DoStep from a host's worker thread
 * several times slower than from its main thread (bench/bench_fmu.py measures both). The pinned
 * state is deleted by a thread-specific destructor when the thread exits; it is kept in that
 * destructor's own key because glibc clears CPython's key (created earlier) before ours runs. */
static pthread_key_t g_pinned_key;
static pthread_once_t g_pinned_once = PTHREAD_ONCE_INIT;
static char g_own_state; /* the key's value in the thread that started the interpreter: nothing to delete */

static void unpin_thread_state(void *pinned) {
    if (pinned == &g_own_state) return;
    PyThreadState *tstate = pinned;
    PyEval_RestoreThread(tstate);
    PyThreadState_Clear(tstate);
    PyThreadState_DeleteCurrent(); /* releases the GIL */
}

static void make_pinned_key(void) { pthread_key_create(&g_pinned_key, unpin_thread_state); }

/* PyGILState_Ensure for an FMI call; a thread's first call creates its thread state and keeps it. */
static PyGILState_STATE enter_python(void) {
    pthread_once(&g_pinned_once, make_pinned_key);
    if (pthread_getspecific(g_pinned_key) == NULL) {
        if (PyGILState_GetThisThreadState() != NULL) {
            pthread_setspecific(g_pinned_key, &g_own_state);
        } else {
            (void)PyGILState_Ensure(); /* the thread's state, its counter at 1 from now on */
            pthread_setspecific(g_pinned_key, PyEval_SaveThread());
        }
    }
    return PyGILState_Ensure();
}

/* Run before the slave is imported. pythonfmu's Fmi2Slave calls uuid.uuid1(); without the _uuid
 * extension, uuid.getnode() would spawn `ip` and `ifconfig` child processes of the host. */
static const char BOOTSTRAP[] =
    "import uuid\n"
    "uuid._node = uuid._random_getnode()\n";

/* ---- logging ---------------------------------------------------------------------------------- */

static const char *status_category(const Instance *inst, fmi2Status status) {
    const char *wanted = STATUS_CATEGORY[status <= fmi2Fatal ? status : 0];
    for (int i = 0; i < inst->n_categories; i++)
        if (strcmp(inst->categories[i], wanted) == 0) return inst->categories[i];
    for (int i = 0; i < inst->n_categories; i++)
        if (strcmp(inst->categories[i], "logAll") == 0) return inst->categories[i];
    return inst->n_categories > 0 ? inst->categories[0] : "logAll";
}

static int find_category(const Instance *inst, const char *category) {
    for (int i = 0; category != NULL && i < inst->n_categories; i++)
        if (strcmp(inst->categories[i], category) == 0) return i;
    return -1;
}

/* Messages of status fmi2Error and fmi2Fatal are always passed (they explain a failing call; FMI
 * 2.0, 2.1.3 asks for them "before returning this status", without regard to the logging
 * settings); every other one (fmi2OK, fmi2Warning, fmi2Discard) only when its category is switched
 * on by loggingOn / fmi2SetDebugLogging ("respecting the current logging settings"). A category
 * the slave did not declare becomes the one of the message's status. */
static void emit(const Instance *inst, fmi2Status status, const char *category, const char *message) {
    if (inst->cb.logger == NULL) return;
    int i = find_category(inst, category);
    if (i < 0) {
        category = status_category(inst, status);
        i = find_category(inst, category);
    }
    if (status >= fmi2Error || (i >= 0 && inst->enabled[i]))
        inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, category, "%s", message);
}

static void logf_(const Instance *inst, fmi2Status status, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void logf_(const Instance *inst, fmi2Status status, const char *fmt, ...) {
    char buf[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    emit(inst, status, status_category(inst, status), buf);
}

/* Before an instance exists (fmi2Instantiate failing): the callbacks and name are all there is. */
static void log_instantiate_error(const fmi2CallbackFunctions *cb, const char *name, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void log_instantiate_error(const fmi2CallbackFunctions *cb, const char *name, const char *fmt, ...) {
    if (cb == NULL || cb->logger == NULL) return;
    char buf[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    cb->logger(cb->componentEnvironment, name ? name : "", fmi2Error, "logStatusError", "%s", buf);
}

/* The pending Python exception as text ("Type: message" and its traceback), cleared. */
static void exception_text(char *buf, size_t size) {
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    buf[0] = '\0';
    PyObject *text = NULL;
    PyObject *traceback = PyImport_ImportModule("traceback");
    if (traceback != NULL && value != NULL) {
        PyObject *lines = PyObject_CallMethod(traceback, "format_exception", "OOO", type, value, tb ? tb : Py_None);
        if (lines != NULL) {
            PyObject *empty = PyUnicode_FromString("");
            if (empty != NULL) text = PyUnicode_Join(empty, lines);
            Py_XDECREF(empty);
            Py_DECREF(lines);
        }
    }
    if (text == NULL) {
        PyErr_Clear();
        text = value ? PyObject_Str(value) : NULL;
    }
    const char *utf8 = text ? PyUnicode_AsUTF8(text) : NULL;
    snprintf(buf, size, "%s", utf8 ? utf8 : "unknown Python error");
    size_t n = strlen(buf);
    while (n > 0 && buf[n - 1] == '\n') buf[--n] = '\0';
    PyErr_Clear();
    Py_XDECREF(text);
    Py_XDECREF(traceback);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
}

static fmi2Status drain_log_queue(Instance *inst);

/* The pending exception, as fmi2Error, logged with its traceback after what the slave logged
 * before raising it; unless the slave logged at Error or worse in this call: it has said why it
 * refused (invalid parameters), and its message stands alone, without a traceback that would read
 * as a crash. */
static fmi2Status python_error(Instance *inst, const char *what) {
    char buf[4096];
    exception_text(buf, sizeof buf);
    if (drain_log_queue(inst) < fmi2Error) logf_(inst, fmi2Error, "%s failed: %s", what, buf);
    return fmi2Error;
}

/* Hand the slave's queued LogMsg objects to the logger (status, category, msg); the worst status
 * among them (fmi2OK if none). */
static fmi2Status drain_log_queue(Instance *inst) {
    PyObject *queue = inst->log_queue;
    if (queue == NULL || !PyList_Check(queue) || PyList_GET_SIZE(queue) == 0) return fmi2OK;
    PyObject *items = PyList_GetSlice(queue, 0, PyList_GET_SIZE(queue));
    PyList_SetSlice(queue, 0, PyList_GET_SIZE(queue), NULL);
    if (items == NULL) {
        PyErr_Clear();
        return fmi2OK;
    }
    fmi2Status worst = fmi2OK;
    for (Py_ssize_t i = 0; i < PyList_GET_SIZE(items); i++) {
        PyObject *item = PyList_GET_ITEM(items, i);
        PyObject *status = PyObject_GetAttrString(item, "status");
        PyObject *category = PyObject_GetAttrString(item, "category");
        PyObject *msg = PyObject_GetAttrString(item, "msg");
        long s = status ? PyLong_AsLong(status) : fmi2OK;
        if (s < fmi2OK || s > fmi2Fatal) s = fmi2OK;
        const char *cat = category && PyUnicode_Check(category) ? PyUnicode_AsUTF8(category) : NULL;
        PyObject *msg_str = msg ? PyObject_Str(msg) : NULL;
        const char *text = msg_str ? PyUnicode_AsUTF8(msg_str) : NULL;
        PyErr_Clear();
        emit(inst, (fmi2Status)s, cat ? cat : status_category(inst, (fmi2Status)s), text ? text : "");
        if (s > worst) worst = (fmi2Status)s;
        Py_XDECREF(msg_str);
        Py_XDECREF(status);
        Py_XDECREF(category);
        Py_XDECREF(msg);
    }
    Py_DECREF(items);
    return worst;
}

/* ---- resource URI (RFC 8089 file URIs, RFC 3986 percent-encoding) ---------------------------- */

static int hexval(int c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The local path a file URI names (malloc'd), or NULL with *why set. Accepts file:///p,
 * file:/p and file://localhost/p; decodes every %XX escape. */
static char *file_uri_to_path(const char *uri, const char **why) {
    if (uri == NULL) {
        *why = "fmuResourceLocation is NULL";
        return NULL;
    }
    if (strncasecmp(uri, "file:", 5) != 0) {
        *why = "not a file URI (expected file:///absolute/path)";
        return NULL;
    }
    const char *p = uri + 5;
    if (p[0] == '/' && p[1] == '/') {
        const char *host = p + 2;
        const char *slash = strchr(host, '/');
        size_t host_len = slash ? (size_t)(slash - host) : strlen(host);
        if (!(host_len == 0 || (host_len == 9 && strncasecmp(host, "localhost", 9) == 0))) {
            *why = "the file URI names a remote host (only an empty host or localhost is local)";
            return NULL;
        }
        if (slash == NULL) {
            *why = "the file URI has no path";
            return NULL;
        }
        p = slash;
    }
    if (p[0] != '/') {
        *why = "the file URI's path is not absolute";
        return NULL;
    }
    if (strpbrk(p, "?#") != NULL) {
        *why = "the file URI has a query or fragment ('?' and '#' in a path must be percent-encoded)";
        return NULL;
    }
    char *path = malloc(strlen(p) + 1);
    if (path == NULL) {
        *why = "out of memory";
        return NULL;
    }
    char *out = path;
    for (; *p; p++) {
        if (*p != '%') {
            *out++ = *p;
            continue;
        }
        int hi = hexval((unsigned char)p[1]), lo = hi < 0 ? -1 : hexval((unsigned char)p[2]);
        if (hi < 0 || lo < 0) {
            free(path);
            *why = "the file URI has a malformed percent-escape (expected %XX, X a hex digit)";
            return NULL;
        }
        if (hi == 0 && lo == 0) {
            free(path);
            *why = "the file URI encodes a NUL byte (%00)";
            return NULL;
        }
        *out++ = (char)(hi * 16 + lo);
        p += 2;
    }
    *out = '\0';
    while (out - path > 1 && out[-1] == '/') *--out = '\0';
    return path;
}

/* ---- resources/fmi2python.cfg ------------------------------------------------------------------ */

typedef struct {
    char module[256], cls[256], guid[256], stdlib[256];
} SlaveConfig;

static char *trim(char *s) {
    while (isspace((unsigned char)*s)) s++;
    char *e = s + strlen(s);
    while (e > s && isspace((unsigned char)e[-1])) *--e = '\0';
    return s;
}

static int read_config(const char *resources, SlaveConfig *cfg, char *why, size_t why_size) {
    char path[4096];
    snprintf(path, sizeof path, "%s/fmi2python.cfg", resources);
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        snprintf(why, why_size, "cannot read %s: %s", path, strerror(errno));
        return 0;
    }
    memset(cfg, 0, sizeof *cfg);
    char line[1024];
    while (fgets(line, sizeof line, f)) {
        char *s = trim(line);
        if (*s == '#' || *s == '\0') continue;
        char *eq = strchr(s, '=');
        if (eq == NULL) continue;
        *eq = '\0';
        char *key = trim(s), *value = trim(eq + 1);
        char *dst = strcmp(key, "module") == 0   ? cfg->module
                    : strcmp(key, "class") == 0  ? cfg->cls
                    : strcmp(key, "guid") == 0   ? cfg->guid
                    : strcmp(key, "stdlib") == 0 ? cfg->stdlib
                                                 : NULL;
        if (dst != NULL) snprintf(dst, 256, "%s", value);
    }
    fclose(f);
    const char *missing = !*cfg->module ? "module" : !*cfg->cls ? "class" : !*cfg->guid ? "guid" : !*cfg->stdlib ? "stdlib" : NULL;
    if (missing != NULL) {
        snprintf(why, why_size, "%s has no '%s = ...' line", path, missing);
        return 0;
    }
    return 1;
}

/* Start the interpreter: isolated (no environment variables, no user site, no site module, no
 * signal handlers), its module search path only the FMU's stdlib zip and resources directory. */
static int start_python(const char *resources, const SlaveConfig *cfg) {
    PyStatus status;
    PyPreConfig pre;
    PyPreConfig_InitIsolatedConfig(&pre);
    pre.utf8_mode = 1;
    status = Py_PreInitialize(&pre);
    if (PyStatus_Exception(status)) goto failed;

    PyConfig config;
    PyConfig_InitIsolatedConfig(&config);
    config.install_signal_handlers = 0;
    config.site_import = 0;
    config.user_site_directory = 0;
    config.write_bytecode = 0;
    config.parse_argv = 0;
    config.configure_c_stdio = 0;
    config.pathconfig_warnings = 0;
    config.safe_path = 1;
    char zip[4096];
    snprintf(zip, sizeof zip, "%s/%s", resources, cfg->stdlib);
    wchar_t *wzip = Py_DecodeLocale(zip, NULL), *wres = Py_DecodeLocale(resources, NULL);
    if (wzip == NULL || wres == NULL) {
        PyMem_RawFree(wzip);
        PyMem_RawFree(wres);
        PyConfig_Clear(&config);
        snprintf(g_python_error, sizeof g_python_error, "cannot decode the resources path %s", resources);
        return 0;
    }
    status = PyConfig_SetString(&config, &config.home, wres);
    if (!PyStatus_Exception(status)) status = PyConfig_SetString(&config, &config.program_name, L"fmi2python");
    config.module_search_paths_set = 1;
    if (!PyStatus_Exception(status)) status = PyWideStringList_Append(&config.module_search_paths, wzip);
    if (!PyStatus_Exception(status)) status = PyWideStringList_Append(&config.module_search_paths, wres);
    PyMem_RawFree(wzip);
    PyMem_RawFree(wres);
    if (!PyStatus_Exception(status)) status = Py_InitializeFromConfig(&config);
    PyConfig_Clear(&config);
    if (PyStatus_Exception(status)) goto failed;
    if (PyRun_SimpleString(BOOTSTRAP) != 0) {
        snprintf(g_python_error, sizeof g_python_error, "the embedded interpreter's bootstrap failed (%s)", zip);
        PyEval_SaveThread();
        return 0;
    }
    PyEval_SaveThread(); /* every FMI call takes the GIL with enter_python */
    return 1;

failed:
    snprintf(g_python_error, sizeof g_python_error, "the embedded Python did not start: %s%s%s",
             status.func ? status.func : "", status.func ? ": " : "", status.err_msg ? status.err_msg : "");
    return 0;
}

/* The interpreter runs the slave of one resources directory; `dir` is stat() of `resources`. Another
 * spelling of the same directory (`a//resources`, `a/./resources`, `a/binaries/../resources`, a
 * symbolic link) is the same directory: compared by device and inode, not by path string. */
static int ensure_python(const char *resources, const struct stat *dir, const SlaveConfig *cfg, char *why,
                         size_t why_size) {
    pthread_mutex_lock(&g_lock);
    if (g_python == 0) {
        g_python = start_python(resources, cfg) ? 1 : -1;
        if (g_python == 1) {
            g_resources = strdup(resources);
            g_resources_dev = dir->st_dev;
            g_resources_ino = dir->st_ino;
        }
    }
    int ok = g_python == 1;
    if (!ok) snprintf(why, why_size, "%s", g_python_error);
    else if (dir->st_dev != g_resources_dev || dir->st_ino != g_resources_ino) {
        snprintf(why, why_size,
                 "this binary already runs the slave from %s; an FMU extracted elsewhere (%s) must be loaded "
                 "from its own copy of the binary", g_resources, resources);
        ok = 0;
    }
    pthread_mutex_unlock(&g_lock);
    return ok;
}

/* ---- the slave object ------------------------------------------------------------------------- */

static long enum_value(PyObject *e, long none) {
    if (e == NULL || e == Py_None) return none;
    PyObject *v = PyObject_GetAttrString(e, "value");
    long r = v ? PyLong_AsLong(v) : none;
    Py_XDECREF(v);
    PyErr_Clear();
    return r;
}

static void clear_cache(VrCache *c) {
    free(c->vrs);
    Py_XDECREF(c->list);
    memset(c, 0, sizeof *c);
}

static void drop_slave(Instance *inst) {
    Py_CLEAR(inst->slave);
    Py_CLEAR(inst->log_queue);
    for (int t = 0; t < N_TYPES; t++) {
        Py_CLEAR(inst->get[t]);
        Py_CLEAR(inst->set[t]);
        clear_cache(&inst->get_cache[t]);
        clear_cache(&inst->set_cache[t]);
    }
    Py_CLEAR(inst->setup_experiment);
    Py_CLEAR(inst->enter_init);
    Py_CLEAR(inst->exit_init);
    Py_CLEAR(inst->do_step);
    Py_CLEAR(inst->terminate);
    Py_CLEAR(inst->get_state);
    Py_CLEAR(inst->set_state);
    Py_CLEAR(inst->state_to_bytes);
    Py_CLEAR(inst->state_from_bytes);
    Py_CLEAR(inst->strings);
    for (size_t i = 0; i < inst->n_vars; i++) free((char *)inst->vars[i].name);
    free(inst->vars);
    inst->vars = NULL;
    inst->n_vars = 0;
    for (int i = 0; i < inst->n_categories; i++) free(inst->categories[i]);
    inst->n_categories = 0;
}

/* Read the slave's variables (vars: value reference -> ScalarVariable) into the C table. */
static int read_variables(Instance *inst) {
    PyObject *vars = PyObject_GetAttrString(inst->slave, "vars");
    PyObject *items = vars ? PyMapping_Items(vars) : NULL;
    Py_XDECREF(vars);
    if (items == NULL) return 0;
    Py_ssize_t n = PyList_GET_SIZE(items);
    size_t max_vr = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        size_t vr = PyLong_AsSize_t(PyTuple_GET_ITEM(PyList_GET_ITEM(items, i), 0));
        if (PyErr_Occurred()) goto fail;
        if (vr + 1 > max_vr) max_vr = vr + 1;
    }
    inst->vars = calloc(max_vr ? max_vr : 1, sizeof *inst->vars);
    if (inst->vars == NULL) goto fail;
    inst->n_vars = max_vr;
    for (size_t i = 0; i < max_vr; i++) inst->vars[i].type = T_NONE;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *pair = PyList_GET_ITEM(items, i);
        size_t vr = PyLong_AsSize_t(PyTuple_GET_ITEM(pair, 0));
        PyObject *var = PyTuple_GET_ITEM(pair, 1);
        const char *type_name = Py_TYPE(var)->tp_name;
        VarInfo *info = &inst->vars[vr];
        info->type = T_NONE;
        for (int t = 0; t < N_TYPES; t++)
            if (strcmp(type_name, TYPE_NAMES[t]) == 0) info->type = (signed char)t;
        PyObject *attr = PyObject_GetAttrString(var, "causality");
        info->causality = (signed char)enum_value(attr, CAUS_LOCAL);
        Py_XDECREF(attr);
        attr = PyObject_GetAttrString(var, "variability");
        info->variability = (signed char)enum_value(attr, VARI_CONTINUOUS);
        Py_XDECREF(attr);
        attr = PyObject_GetAttrString(var, "initial");
        info->initial = (signed char)enum_value(attr, INIT_NONE);
        Py_XDECREF(attr);
        attr = PyObject_GetAttrString(var, "name");
        const char *name = attr ? PyUnicode_AsUTF8(attr) : NULL;
        info->name = strdup(name ? name : "?");
        Py_XDECREF(attr);
        PyErr_Clear();
    }
    Py_DECREF(items);
    return 1;
fail:
    Py_DECREF(items);
    return 0;
}

static int read_categories(Instance *inst, int logging_on) {
    PyObject *cats = PyObject_GetAttrString(inst->slave, "log_categories");
    PyObject *keys = cats ? PyMapping_Keys(cats) : NULL;
    Py_XDECREF(cats);
    if (keys == NULL) return 0;
    for (Py_ssize_t i = 0; i < PyList_GET_SIZE(keys) && inst->n_categories < MAX_CATEGORIES; i++) {
        const char *s = PyUnicode_AsUTF8(PyList_GET_ITEM(keys, i));
        if (s == NULL) continue;
        inst->categories[inst->n_categories] = strdup(s);
        inst->enabled[inst->n_categories++] = (unsigned char)(logging_on != 0);
    }
    PyErr_Clear();
    Py_DECREF(keys);
    return 1;
}

static int create_slave(Instance *inst, const SlaveConfig *cfg, int logging_on, char *why, size_t why_size) {
    PyObject *module = PyImport_ImportModule(cfg->module);
    PyObject *cls = module ? PyObject_GetAttrString(module, cfg->cls) : NULL;
    Py_XDECREF(module);
    PyObject *kwargs = cls ? Py_BuildValue("{s:s,s:s,s:O}", "instance_name", inst->name, "resources", inst->resources,
                                           "visible", inst->visible ? Py_True : Py_False)
                           : NULL;
    PyObject *args = kwargs ? PyTuple_New(0) : NULL;
    inst->slave = args ? PyObject_Call(cls, args, kwargs) : NULL;
    Py_XDECREF(args);
    Py_XDECREF(kwargs);
    Py_XDECREF(cls);
    if (inst->slave == NULL) {
        char buf[4096];
        exception_text(buf, sizeof buf);
        snprintf(why, why_size, "creating %s.%s failed: %s", cfg->module, cfg->cls, buf);
        return 0;
    }
#define BIND(field, name)                                                            \
    if ((inst->field = PyObject_GetAttrString(inst->slave, name)) == NULL) goto missing;
    for (int t = 0; t < N_TYPES; t++) {
        BIND(get[t], GETTERS[t])
        BIND(set[t], SETTERS[t])
    }
    BIND(setup_experiment, "setup_experiment")
    BIND(enter_init, "enter_initialization_mode")
    BIND(exit_init, "exit_initialization_mode")
    BIND(do_step, "do_step")
    BIND(terminate, "terminate")
    BIND(get_state, "_get_fmu_state")
    BIND(set_state, "_set_fmu_state")
    BIND(state_to_bytes, "_fmu_state_to_bytes")
    BIND(state_from_bytes, "_fmu_state_from_bytes")
    BIND(log_queue, "log_queue")
#undef BIND
    if (!read_variables(inst) || !read_categories(inst, logging_on)) goto missing;
    return 1;
missing: {
    char buf[4096];
    exception_text(buf, sizeof buf);
    snprintf(why, why_size, "%s.%s is not a pythonfmu Fmi2Slave: %s", cfg->module, cfg->cls, buf);
    return 0;
}
}

/* ---- instance handling -------------------------------------------------------------------- */

static Instance *as_instance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    return inst != NULL && inst->magic == INSTANCE_MAGIC ? inst : NULL;
}

/* Every FMI call on an instance: the instance checked, the GIL taken; a failed fmi2Reset leaves
 * no slave, and then only fmi2FreeInstance is possible. */
#define ENTER(c)                                                                                  \
    Instance *inst = as_instance(c);                                                              \
    if (inst == NULL) return fmi2Error;                                                           \
    if (inst->slave == NULL) {                                                                    \
        log_instantiate_error(&inst->cb, inst->name, "%s: this instance has no slave (fmi2Reset failed); " \
                              "only fmi2FreeInstance is possible", __func__);                     \
        return fmi2Error;                                                                         \
    }                                                                                             \
    PyGILState_STATE gil_ = enter_python();                                                       \
    fmi2Status status_ = fmi2OK;
#define RETURN(s)                                         \
    do {                                                  \
        status_ = (s);                                    \
        goto leave_;                                      \
    } while (0)
#define LEAVE                                             \
    leave_:                                               \
    drain_log_queue(inst);                                \
    PyGILState_Release(gil_);                             \
    return status_;

static int require_mode(Instance *inst, const char *fn, unsigned allowed) {
    if (allowed & (1u << inst->mode)) return 1;
    logf_(inst, fmi2Error, "%s is not allowed in %s", fn, MODE_NAMES[inst->mode]);
    return 0;
}
#define M(mode) (1u << (mode))

static void free_instance(Instance *inst) {
    if (inst == NULL) return;
    inst->magic = 0;
    free(inst->name);
    free(inst->resources);
    free(inst);
}

static int check_guid(const char *given, const char *expected) {
    /* GUIDs compare without braces and case-insensitively. */
    while (*given == '{') given++;
    while (*expected == '{') expected++;
    size_t a = strcspn(given, "}"), b = strcspn(expected, "}");
    return a == b && strncasecmp(given, expected, a) == 0;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (functions == NULL) return NULL;
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        log_instantiate_error(functions, instanceName,
                              "fmi2Instantiate: fmuType %d is not fmi2CoSimulation; this FMU only supports co-simulation",
                              (int)fmuType);
        return NULL;
    }
    const char *why = NULL;
    char *resources = file_uri_to_path(fmuResourceLocation, &why);
    if (resources == NULL) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: fmuResourceLocation '%s' is unusable: %s",
                              fmuResourceLocation ? fmuResourceLocation : "(null)", why);
        return NULL;
    }
    SlaveConfig cfg;
    char reason[4096];
    struct stat st;
    if (stat(resources, &st) != 0 || !S_ISDIR(st.st_mode)) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: the resources directory %s (from '%s') does not exist",
                              resources, fmuResourceLocation);
        free(resources);
        return NULL;
    }
    if (!read_config(resources, &cfg, reason, sizeof reason)) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: %s", reason);
        free(resources);
        return NULL;
    }
    if (fmuGUID == NULL || !check_guid(fmuGUID, cfg.guid)) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: GUID '%s' does not match this FMU's '%s'",
                              fmuGUID ? fmuGUID : "(null)", cfg.guid);
        free(resources);
        return NULL;
    }
    if (!ensure_python(resources, &st, &cfg, reason, sizeof reason)) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: %s", reason);
        free(resources);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (inst == NULL) {
        free(resources);
        return NULL;
    }
    inst->magic = INSTANCE_MAGIC;
    inst->name = strdup(instanceName);
    inst->cb = *functions;
    inst->resources = resources;
    inst->visible = visible != fmi2False;
    inst->mode = MODE_INSTANTIATED;
    if (inst->name == NULL) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: out of memory");
        free_instance(inst);
        return NULL;
    }
    PyGILState_STATE gil = enter_python();
    int ok = create_slave(inst, &cfg, loggingOn != fmi2False, reason, sizeof reason);
    if (ok) drain_log_queue(inst);
    else drop_slave(inst);
    PyGILState_Release(gil);
    if (!ok) {
        log_instantiate_error(functions, instanceName, "fmi2Instantiate: %s", reason);
        free_instance(inst);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = as_instance(c);
    if (inst == NULL) return;
    PyGILState_STATE gil = enter_python();
    while (inst->states) release_state(inst->states); /* FMU states end with their instance */
    drop_slave(inst);
    PyGC_Collect(); /* slaves hold reference cycles (their variables' getters close over self) */
    PyGILState_Release(gil);
    free_instance(inst);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

/* fmi2SetDebugLogging: nCategories = 0 switches every category; so does the category logAll ("Log
 * all messages", FMI 2.0, 2.2.4 and the modelDescription's LogCategories): on, every message is
 * passed; off, none but those of fmi2Error and fmi2Fatal. Categories named later in the same call
 * or in later calls switch single categories again (logAll on, then logStatusWarning off: all but
 * warnings). */
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    ENTER(c)
    const unsigned char on = (unsigned char)(loggingOn != fmi2False);
    if (nCategories == 0) {
        for (int i = 0; i < inst->n_categories; i++) inst->enabled[i] = on;
        RETURN(fmi2OK);
    }
    if (categories == NULL) {
        logf_(inst, fmi2Error, "fmi2SetDebugLogging: categories is NULL but nCategories = %zu", nCategories);
        RETURN(fmi2Error);
    }
    for (size_t k = 0; k < nCategories; k++) {
        int found = -1;
        for (int i = 0; categories[k] && i < inst->n_categories; i++)
            if (strcmp(categories[k], inst->categories[i]) == 0) found = i;
        if (found < 0) {
            logf_(inst, fmi2Error, "fmi2SetDebugLogging: '%s' is not a log category of this FMU (see LogCategories)",
                  categories[k] ? categories[k] : "(null)");
            RETURN(fmi2Error);
        }
    }
    for (size_t k = 0; k < nCategories; k++) {
        int all = strcmp(categories[k], "logAll") == 0;
        for (int i = 0; i < inst->n_categories; i++)
            if (all || strcmp(categories[k], inst->categories[i]) == 0) inst->enabled[i] = on;
    }
    LEAVE
}

/* Call a cached method; NULL (exception pending) on failure. */
static PyObject *call(PyObject *method, PyObject *const *args, size_t nargs) {
    return PyObject_Vectorcall(method, args, nargs, NULL);
}

static fmi2Status call_void(Instance *inst, PyObject *method, PyObject *const *args, size_t nargs, const char *what) {
    PyObject *r = call(method, args, nargs);
    if (r == NULL) return python_error(inst, what);
    Py_DECREF(r);
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER(c)
    if (!require_mode(inst, "fmi2SetupExperiment", M(MODE_INSTANTIATED))) RETURN(fmi2Error);
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        logf_(inst, fmi2Error, "fmi2SetupExperiment: startTime = %g s must be finite and stopTime = %g s >= startTime",
              startTime, stopTime);
        RETURN(fmi2Error);
    }
    PyObject *args[3] = {PyFloat_FromDouble(startTime), stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None),
                         toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None)};
    fmi2Status s = call_void(inst, inst->setup_experiment, args, 3, "setup_experiment");
    for (int i = 0; i < 3; i++) Py_XDECREF(args[i]);
    if (s == fmi2OK) {
        inst->time_s = startTime;
        inst->stop_defined = stopTimeDefined != fmi2False;
        inst->stop_time = inst->stop_defined ? stopTime : 0.0;
    }
    RETURN(s);
    LEAVE
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ENTER(c)
    if (!require_mode(inst, "fmi2EnterInitializationMode", M(MODE_INSTANTIATED))) RETURN(fmi2Error);
    fmi2Status s = call_void(inst, inst->enter_init, NULL, 0, "enter_initialization_mode");
    if (s == fmi2OK) inst->mode = MODE_INIT;
    RETURN(s);
    LEAVE
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ENTER(c)
    if (!require_mode(inst, "fmi2ExitInitializationMode", M(MODE_INIT))) RETURN(fmi2Error);
    fmi2Status s = call_void(inst, inst->exit_init, NULL, 0, "exit_initialization_mode");
    if (s == fmi2OK) inst->mode = MODE_STEP;
    RETURN(s);
    LEAVE
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ENTER(c)
    if (!require_mode(inst, "fmi2Terminate", M(MODE_STEP))) RETURN(fmi2Error);
    fmi2Status s = call_void(inst, inst->terminate, NULL, 0, "terminate");
    inst->mode = MODE_TERMINATED;
    RETURN(s);
    LEAVE
}

fmi2Status fmi2Reset(fmi2Component c) {
    ENTER(c)
    /* A fresh slave object: every variable back to its start value, as after fmi2Instantiate. */
    SlaveConfig cfg;
    char reason[4096];
    int logging = 0;
    for (int i = 0; i < inst->n_categories; i++) logging |= inst->enabled[i];
    if (!read_config(inst->resources, &cfg, reason, sizeof reason)) {
        logf_(inst, fmi2Error, "fmi2Reset: %s", reason);
        RETURN(fmi2Error);
    }
    unsigned char enabled[MAX_CATEGORIES];
    memcpy(enabled, inst->enabled, sizeof enabled);
    drop_slave(inst);
    if (!create_slave(inst, &cfg, logging, reason, sizeof reason)) {
        drop_slave(inst);
        inst->mode = MODE_TERMINATED;
        log_instantiate_error(&inst->cb, inst->name, "fmi2Reset: %s", reason);
        RETURN(fmi2Error);
    }
    memcpy(inst->enabled, enabled, sizeof enabled);
    inst->mode = MODE_INSTANTIATED;
    inst->time_s = 0.0;
    inst->stop_defined = 0;
    inst->stop_time = 0.0;
    RETURN(fmi2OK);
    LEAVE
}

/* ---- variable access -------------------------------------------------------------------------- */

static int can_set(const VarInfo *v, Mode mode) {
    if (v->variability == VARI_CONSTANT) return 0;
    switch (v->causality) {
    case CAUS_INPUT: return mode != MODE_TERMINATED;
    case CAUS_PARAMETER:
        return mode == MODE_INSTANTIATED || mode == MODE_INIT || (mode == MODE_STEP && v->variability == VARI_TUNABLE);
    case CAUS_LOCAL:
        return (mode == MODE_INSTANTIATED || mode == MODE_INIT) && (v->initial == INIT_EXACT || v->initial == INIT_APPROX);
    default: return 0; /* outputs, calculated parameters, the independent variable */
    }
}

/* Check every value reference (exists, has the type, may be set now) and return the cached list. */
static PyObject *vr_list(Instance *inst, VarType type, int setting, const fmi2ValueReference vr[], size_t nvr,
                         const char *fn) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= inst->n_vars || inst->vars[vr[i]].type == T_NONE) {
            logf_(inst, fmi2Error, "%s: value reference %u does not exist", fn, vr[i]);
            return NULL;
        }
        const VarInfo *v = &inst->vars[vr[i]];
        if (v->type != (signed char)type) {
            logf_(inst, fmi2Error, "%s: value reference %u (%s) is a %s, not a %s", fn, vr[i], v->name,
                  TYPE_NAMES[(int)v->type], TYPE_NAMES[type]);
            return NULL;
        }
        if (setting && !can_set(v, inst->mode)) {
            const char *why = v->causality == CAUS_OUTPUT        ? "it is an output"
                              : v->causality == CAUS_PARAMETER   ? "it is a fixed parameter"
                              : v->variability == VARI_CONSTANT ? "it is a constant"
                                                                 : "its causality does not allow it";
            logf_(inst, fmi2Error, "%s: %s (value reference %u) cannot be set in %s: %s", fn, v->name, vr[i],
                  MODE_NAMES[inst->mode], why);
            return NULL;
        }
    }
    VrCache *cache = setting ? &inst->set_cache[type] : &inst->get_cache[type];
    if (cache->list != NULL && cache->n == nvr && memcmp(cache->vrs, vr, nvr * sizeof *vr) == 0)
        return Py_NewRef(cache->list);
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    if (list == NULL) return NULL;
    for (size_t i = 0; i < nvr; i++) PyList_SET_ITEM(list, (Py_ssize_t)i, PyLong_FromUnsignedLong(vr[i]));
    fmi2ValueReference *copy = malloc(nvr ? nvr * sizeof *vr : 1);
    if (copy != NULL) {
        clear_cache(cache);
        memcpy(copy, vr, nvr * sizeof *vr);
        cache->vrs = copy;
        cache->n = nvr;
        cache->list = Py_NewRef(list);
    }
    return list;
}

static fmi2Status get_values(fmi2Component c, VarType type, const fmi2ValueReference vr[], size_t nvr, void *value,
                             const char *fn) {
    ENTER(c)
    if (!require_mode(inst, fn, M(MODE_INIT) | M(MODE_STEP) | M(MODE_TERMINATED))) RETURN(fmi2Error);
    if (nvr == 0) RETURN(fmi2OK);
    if (vr == NULL || value == NULL) {
        logf_(inst, fmi2Error, "%s: vr or value is NULL", fn);
        RETURN(fmi2Error);
    }
    PyObject *vrs = vr_list(inst, type, 0, vr, nvr, fn);
    if (vrs == NULL) RETURN(PyErr_Occurred() ? python_error(inst, fn) : fmi2Error);
    PyObject *result = call(inst->get[type], &vrs, 1);
    Py_DECREF(vrs);
    if (result == NULL) RETURN(python_error(inst, GETTERS[type]));
    PyObject *seq = PySequence_Fast(result, "the getter did not return a sequence");
    Py_DECREF(result);
    if (seq == NULL) RETURN(python_error(inst, GETTERS[type]));
    if ((size_t)PySequence_Fast_GET_SIZE(seq) != nvr) {
        logf_(inst, fmi2Error, "%s: %s returned %zd values for %zu value references", fn, GETTERS[type],
              PySequence_Fast_GET_SIZE(seq), nvr);
        Py_DECREF(seq);
        RETURN(fmi2Error);
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    if (type == T_STRING) {
        Py_CLEAR(inst->strings);
        inst->strings = PyList_New(0);
    }
    for (size_t i = 0; i < nvr; i++) {
        PyObject *item = items[i];
        switch (type) {
        case T_REAL: {
            double d = PyFloat_AsDouble(item);
            if (d == -1.0 && PyErr_Occurred()) goto bad;
            ((fmi2Real *)value)[i] = d;
            break;
        }
        case T_INTEGER: {
            long l = PyLong_AsLong(item);
            if ((l == -1 && PyErr_Occurred()) || l < INT32_MIN || l > INT32_MAX) goto bad;
            ((fmi2Integer *)value)[i] = (fmi2Integer)l;
            break;
        }
        case T_BOOLEAN: {
            int b = PyObject_IsTrue(item);
            if (b < 0) goto bad;
            ((fmi2Boolean *)value)[i] = b ? fmi2True : fmi2False;
            break;
        }
        default: {
            const char *s = PyUnicode_Check(item) ? PyUnicode_AsUTF8(item) : NULL;
            if (s == NULL || inst->strings == NULL || PyList_Append(inst->strings, item) != 0) goto bad;
            ((fmi2String *)value)[i] = s;
            break;
        }
        }
        continue;
    bad:
        PyErr_Clear();
        logf_(inst, fmi2Error, "%s: %s returned %s for %s (value reference %u), not a %s", fn, GETTERS[type],
              Py_TYPE(item)->tp_name, inst->vars[vr[i]].name, vr[i], TYPE_NAMES[type]);
        Py_DECREF(seq);
        RETURN(fmi2Error);
    }
    Py_DECREF(seq);
    LEAVE
}

static fmi2Status set_values(fmi2Component c, VarType type, const fmi2ValueReference vr[], size_t nvr, const void *value,
                             const char *fn) {
    ENTER(c)
    if (!require_mode(inst, fn, M(MODE_INSTANTIATED) | M(MODE_INIT) | M(MODE_STEP))) RETURN(fmi2Error);
    if (nvr == 0) RETURN(fmi2OK);
    if (vr == NULL || value == NULL) {
        logf_(inst, fmi2Error, "%s: vr or value is NULL", fn);
        RETURN(fmi2Error);
    }
    PyObject *vrs = vr_list(inst, type, 1, vr, nvr, fn);
    if (vrs == NULL) RETURN(PyErr_Occurred() ? python_error(inst, fn) : fmi2Error);
    PyObject *values = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; values != NULL && i < nvr; i++) {
        PyObject *item;
        switch (type) {
        case T_REAL: item = PyFloat_FromDouble(((const fmi2Real *)value)[i]); break;
        case T_INTEGER: item = PyLong_FromLong(((const fmi2Integer *)value)[i]); break;
        case T_BOOLEAN: item = PyBool_FromLong(((const fmi2Boolean *)value)[i] != fmi2False); break;
        default: {
            const char *s = ((const fmi2String *)value)[i];
            item = s ? PyUnicode_DecodeUTF8(s, (Py_ssize_t)strlen(s), "strict") : NULL;
            if (s == NULL) PyErr_Format(PyExc_ValueError, "value %zu is NULL", i);
            break;
        }
        }
        if (item == NULL) {
            Py_CLEAR(values);
            break;
        }
        PyList_SET_ITEM(values, (Py_ssize_t)i, item);
    }
    if (values == NULL) {
        Py_DECREF(vrs);
        RETURN(python_error(inst, fn));
    }
    PyObject *args[2] = {vrs, values};
    fmi2Status s = call_void(inst, inst->set[type], args, 2, SETTERS[type]);
    Py_DECREF(vrs);
    Py_DECREF(values);
    RETURN(s);
    LEAVE
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return get_values(c, T_REAL, vr, nvr, value, "fmi2GetReal");
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return get_values(c, T_INTEGER, vr, nvr, value, "fmi2GetInteger");
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return get_values(c, T_BOOLEAN, vr, nvr, value, "fmi2GetBoolean");
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    return get_values(c, T_STRING, vr, nvr, value, "fmi2GetString");
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return set_values(c, T_REAL, vr, nvr, value, "fmi2SetReal");
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return set_values(c, T_INTEGER, vr, nvr, value, "fmi2SetInteger");
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return set_values(c, T_BOOLEAN, vr, nvr, value, "fmi2SetBoolean");
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    return set_values(c, T_STRING, vr, nvr, value, "fmi2SetString");
}

/* ---- stepping ---------------------------------------------------------------------------------- */

/* How far currentCommunicationPoint may be from the FMU's time, and a step's end past stopTime:
 * rounding of the host's clock (t + h summed, or k * h), never a skipped, repeated or extra step
 * (a step of 1 ns at t = 1 s is 1e-9 s). */
static double time_tolerance(double t) { return 1e-9 * fmax(1.0, fabs(t)); }

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ENTER(c)
    if (!require_mode(inst, "fmi2DoStep", M(MODE_STEP))) RETURN(fmi2Error);
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        logf_(inst, fmi2Error, "fmi2DoStep: communicationStepSize = %g s must be > 0 and finite", communicationStepSize);
        RETURN(fmi2Error);
    }
    if (!(fabs(currentCommunicationPoint - inst->time_s) <= time_tolerance(inst->time_s))) {
        logf_(inst, fmi2Error, "fmi2DoStep: currentCommunicationPoint = %.17g s is not the FMU's current time %.17g s",
              currentCommunicationPoint, inst->time_s);
        RETURN(fmi2Error);
    }
    /* FMI 2.0, 2.1.6: "if the environment tries to compute past stopTime the FMU has to return
     * fmi2Error"; the state is unchanged (a shorter step, or fmi2SetFMUstate, may follow). */
    const double end = currentCommunicationPoint + communicationStepSize;
    if (inst->stop_defined && !(end <= inst->stop_time + time_tolerance(inst->stop_time))) {
        logf_(inst, fmi2Error,
              "fmi2DoStep: the step from %.17g s of %.17g s ends at %.17g s, past stopTime = %.17g s "
              "(fmi2SetupExperiment); the state is unchanged",
              currentCommunicationPoint, communicationStepSize, end, inst->stop_time);
        RETURN(fmi2Error);
    }
    PyObject *args[2] = {PyFloat_FromDouble(currentCommunicationPoint), PyFloat_FromDouble(communicationStepSize)};
    PyObject *r = args[0] && args[1] ? call(inst->do_step, args, 2) : NULL;
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    if (r == NULL) RETURN(python_error(inst, "do_step"));
    int done = PyObject_IsTrue(r);
    Py_DECREF(r);
    if (done < 0) RETURN(python_error(inst, "do_step"));
    if (!done) RETURN(fmi2Discard); /* the step was not done; the state is unchanged, the instance usable */
    inst->time_s = end;
    RETURN(fmi2OK);
    LEAVE
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    ENTER(c)
    logf_(inst, fmi2Error, "fmi2CancelStep: there is no asynchronous step to cancel (this FMU never returns fmi2Pending)");
    RETURN(fmi2Error);
    LEAVE
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)value;
    ENTER(c)
    logf_(inst, fmi2Discard, "fmi2GetStatus(%d): not available (this FMU never returns fmi2Pending)", (int)s);
    RETURN(fmi2Discard);
    LEAVE
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    ENTER(c)
    if (s != fmi2LastSuccessfulTime || value == NULL) {
        logf_(inst, fmi2Discard, "fmi2GetRealStatus(%d): only fmi2LastSuccessfulTime is available", (int)s);
        RETURN(fmi2Discard);
    }
    *value = inst->time_s;
    LEAVE
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)value;
    ENTER(c)
    logf_(inst, fmi2Discard, "fmi2GetIntegerStatus(%d): no integer status is defined", (int)s);
    RETURN(fmi2Discard);
    LEAVE
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    ENTER(c)
    if (s != fmi2Terminated || value == NULL) {
        logf_(inst, fmi2Discard, "fmi2GetBooleanStatus(%d): only fmi2Terminated is available", (int)s);
        RETURN(fmi2Discard);
    }
    /* A discarded step leaves the instance usable: it never asks the master to stop. */
    *value = fmi2False;
    LEAVE
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)value;
    ENTER(c)
    logf_(inst, fmi2Discard, "fmi2GetStringStatus(%d): not available (this FMU never returns fmi2Pending)", (int)s);
    RETURN(fmi2Discard);
    LEAVE
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    ENTER(c)
    logf_(inst, fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
    RETURN(fmi2Error);
    LEAVE
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    ENTER(c)
    logf_(inst, fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
    RETURN(fmi2Error);
    LEAVE
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    ENTER(c)
    logf_(inst, fmi2Error, "fmi2GetDirectionalDerivative: not supported (providesDirectionalDerivative = false)");
    RETURN(fmi2Error);
    LEAVE
}

/* ---- FMU states: the slave's state object plus this binary's mode and time ---------------------- */

static State *new_state(Instance *inst) {
    State *st = calloc(1, sizeof *st);
    if (st == NULL) return NULL;
    st->magic = STATE_MAGIC;
    st->owner = inst;
    st->next = inst->states;
    if (inst->states) inst->states->prev = st;
    inst->states = st;
    return st;
}

/* Needs the GIL. */
static void release_state(State *st) {
    if (st->prev) st->prev->next = st->next;
    else st->owner->states = st->next;
    if (st->next) st->next->prev = st->prev;
    st->magic = 0;
    Py_CLEAR(st->slave_state);
    Py_CLEAR(st->bytes);
    free(st);
}

static State *as_state(fmi2FMUstate s) {
    State *st = (State *)s;
    return st != NULL && st->magic == STATE_MAGIC ? st : NULL;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ENTER(c)
    if (FMUstate == NULL) {
        logf_(inst, fmi2Error, "fmi2GetFMUstate: FMUstate is NULL");
        RETURN(fmi2Error);
    }
    State *st = NULL;
    if (*FMUstate != NULL && (st = as_state(*FMUstate)) == NULL) {
        logf_(inst, fmi2Error, "fmi2GetFMUstate: *FMUstate is neither NULL nor a state of this FMU");
        RETURN(fmi2Error);
    }
    PyObject *obj = call(inst->get_state, NULL, 0);
    if (obj == NULL) RETURN(python_error(inst, "_get_fmu_state"));
    if (st == NULL) { /* a new state; an existing one is overwritten in place */
        st = new_state(inst);
        if (st == NULL) {
            Py_DECREF(obj);
            logf_(inst, fmi2Error, "fmi2GetFMUstate: out of memory");
            RETURN(fmi2Error);
        }
        *FMUstate = st;
    }
    Py_XSETREF(st->slave_state, obj);
    Py_CLEAR(st->bytes);
    st->mode = inst->mode;
    st->time_s = inst->time_s;
    LEAVE
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    ENTER(c)
    State *st = as_state(FMUstate);
    if (st == NULL) {
        logf_(inst, fmi2Error, "fmi2SetFMUstate: not a state of this FMU");
        RETURN(fmi2Error);
    }
    PyObject *r = call(inst->set_state, &st->slave_state, 1);
    if (r == NULL) RETURN(python_error(inst, "_set_fmu_state (the state was not restored)"));
    Py_DECREF(r);
    inst->mode = st->mode;
    inst->time_s = st->time_s;
    LEAVE
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ENTER(c)
    if (FMUstate == NULL || *FMUstate == NULL) RETURN(fmi2OK);
    State *st = as_state(*FMUstate);
    if (st == NULL) {
        logf_(inst, fmi2Error, "fmi2FreeFMUstate: not a state of this FMU");
        RETURN(fmi2Error);
    }
    release_state(st);
    *FMUstate = NULL;
    LEAVE
}

/* Serialized: a header (magic, format version, mode, time, length) then the slave's bytes. */
#define SER_MAGIC "FMI2PyS\0"
#define SER_VERSION 1u
#define SER_HEADER (8 + 4 + 4 + 8 + 8)

static PyObject *state_bytes(Instance *inst, State *st) {
    if (st->bytes == NULL) {
        PyObject *b = call(inst->state_to_bytes, &st->slave_state, 1);
        if (b != NULL && !PyBytes_Check(b)) {
            PyErr_Format(PyExc_TypeError, "_fmu_state_to_bytes returned %s, not bytes", Py_TYPE(b)->tp_name);
            Py_CLEAR(b);
        }
        st->bytes = b;
    }
    return st->bytes;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    ENTER(c)
    State *st = as_state(FMUstate);
    if (st == NULL || size == NULL) {
        logf_(inst, fmi2Error, "fmi2SerializedFMUstateSize: not a state of this FMU, or size is NULL");
        RETURN(fmi2Error);
    }
    PyObject *b = state_bytes(inst, st);
    if (b == NULL) RETURN(python_error(inst, "_fmu_state_to_bytes"));
    *size = SER_HEADER + (size_t)PyBytes_GET_SIZE(b);
    LEAVE
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    ENTER(c)
    State *st = as_state(FMUstate);
    if (st == NULL || serializedState == NULL) {
        logf_(inst, fmi2Error, "fmi2SerializeFMUstate: not a state of this FMU, or serializedState is NULL");
        RETURN(fmi2Error);
    }
    PyObject *b = state_bytes(inst, st);
    if (b == NULL) RETURN(python_error(inst, "_fmu_state_to_bytes"));
    uint64_t n = (uint64_t)PyBytes_GET_SIZE(b);
    if (size != SER_HEADER + n) {
        logf_(inst, fmi2Error, "fmi2SerializeFMUstate: size = %zu, but fmi2SerializedFMUstateSize gave %zu", size,
              (size_t)(SER_HEADER + n));
        RETURN(fmi2Error);
    }
    uint32_t version = SER_VERSION, mode = (uint32_t)st->mode;
    char *p = serializedState;
    memcpy(p, SER_MAGIC, 8);
    memcpy(p + 8, &version, 4);
    memcpy(p + 12, &mode, 4);
    memcpy(p + 16, &st->time_s, 8);
    memcpy(p + 24, &n, 8);
    memcpy(p + SER_HEADER, PyBytes_AS_STRING(b), n);
    LEAVE
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    ENTER(c)
    if (serializedState == NULL || FMUstate == NULL) {
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: serializedState or FMUstate is NULL");
        RETURN(fmi2Error);
    }
    State *st = NULL;
    if (*FMUstate != NULL && (st = as_state(*FMUstate)) == NULL) {
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: *FMUstate is neither NULL nor a state of this FMU");
        RETURN(fmi2Error);
    }
    uint32_t version = 0, mode = 0;
    uint64_t n = 0;
    double time_s = 0.0;
    if (size >= SER_HEADER) {
        memcpy(&version, serializedState + 8, 4);
        memcpy(&mode, serializedState + 12, 4);
        memcpy(&time_s, serializedState + 16, 8);
        memcpy(&n, serializedState + 24, 8);
    }
    if (size < SER_HEADER || memcmp(serializedState, SER_MAGIC, 8) != 0 || version != SER_VERSION) {
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: not a serialized state of this FMU (bad header)");
        RETURN(fmi2Error);
    }
    if (n != size - SER_HEADER || mode >= N_MODES || !isfinite(time_s)) {
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: corrupt serialized state (length %llu of %zu bytes, mode %u, time %g)",
              (unsigned long long)n, size, mode, time_s);
        RETURN(fmi2Error);
    }
    PyObject *b = PyBytes_FromStringAndSize(serializedState + SER_HEADER, (Py_ssize_t)n);
    PyObject *obj = b ? call(inst->state_from_bytes, &b, 1) : NULL;
    if (obj == NULL) {
        Py_XDECREF(b);
        RETURN(python_error(inst, "_fmu_state_from_bytes (the serialized state is invalid)"));
    }
    if (obj == Py_None) {
        Py_DECREF(obj);
        Py_DECREF(b);
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: the slave rejected the serialized state");
        RETURN(fmi2Error);
    }
    if (st == NULL) {
        st = new_state(inst);
        if (st == NULL) {
            Py_DECREF(obj);
            Py_DECREF(b);
            logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
            RETURN(fmi2Error);
        }
        *FMUstate = st;
    }
    Py_XSETREF(st->slave_state, obj);
    Py_XSETREF(st->bytes, b);
    st->mode = (Mode)mode;
    st->time_s = time_s;
    LEAVE
}
