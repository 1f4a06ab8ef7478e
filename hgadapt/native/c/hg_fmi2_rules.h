/*
 * hg_fmi2_rules: what every hgadapt FMU checks at its C edge, written once.
 *
 * Included by hg_fmi2.c (the native FMUs) and by hg_pyshim.c (the status shim in front
 * of pythonfmu's binary), so that both runtimes refuse the same calls with the same
 * words:
 * - the FMI 2.0 co-simulation calling sequence (section 4.2.4): the states an instance
 *   goes through, and the states in which each function may be called;
 * - the checks of fmi2Instantiate (instance name, fmuType, GUID) and of fmi2SetupExperiment's times;
 * - the escaping of a message for the host's logger, whose message is a format string;
 * - the longest String value, and what a String must be (UTF-8).
 *
 * Header only (static inline), C99, no allocation.
 */
#ifndef HG_FMI2_RULES_H
#define HG_FMI2_RULES_H

#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"

/* The words of a message in an FMI 2.0 FMU, or in an FMI 3.0 one (HG_FMI3: hg_fmi3.c, which runs this
 * code under its own functions): the function names and the GUID, which FMI 3.0 calls the instantiation token. */
#ifdef HG_FMI3
#define HG_API(fmi2_words, fmi3_words) fmi3_words
#else
#define HG_API(fmi2_words, fmi3_words) fmi2_words
#endif

typedef enum { HG_INSTANTIATED, HG_INITIALIZATION, HG_STEPPING, HG_TERMINATED } hg_phase;

#define HG_IN_INST (1 << HG_INSTANTIATED)
#define HG_IN_INIT (1 << HG_INITIALIZATION)
#define HG_IN_STEP (1 << HG_STEPPING)
#define HG_IN_TERM (1 << HG_TERMINATED)
#define HG_IN_ANY (HG_IN_INST | HG_IN_INIT | HG_IN_STEP | HG_IN_TERM)

/* A String parameter or input holds at most HG_MAX_STRING - 1 bytes (longer values are refused). */
#define HG_MAX_STRING 64

/* The states in which each function may be called (the others are allowed in any state). */
#define HG_SEQ_SETUP_EXPERIMENT HG_IN_INST
#define HG_SEQ_ENTER_INITIALIZATION HG_IN_INST
#define HG_SEQ_EXIT_INITIALIZATION HG_IN_INIT
#define HG_SEQ_TERMINATE HG_IN_STEP
#define HG_SEQ_SET_VALUES (HG_IN_INST | HG_IN_INIT | HG_IN_STEP)
#define HG_SEQ_GET_VALUES (HG_IN_INIT | HG_IN_STEP | HG_IN_TERM)
#define HG_SEQ_GET_FMU_STATE (HG_IN_INIT | HG_IN_STEP | HG_IN_TERM)
#define HG_SEQ_SET_FMU_STATE HG_IN_ANY
#define HG_SEQ_DO_STEP HG_IN_STEP

static inline const char *hg_phase_name(int phase) {
    static const char *const name[] = {"instantiated", "initialization", "stepping", "terminated"};
    return phase >= HG_INSTANTIATED && phase <= HG_TERMINATED ? name[phase] : "unknown";
}

/* 1 if a function allowed in `phases` may be called in `phase`; else 0, with the refusal in msg. */
static inline int hg_sequence_ok(int phase, int phases, const char *fn, char *msg, size_t size) {
    if (phase >= HG_INSTANTIATED && phase <= HG_TERMINATED && (phases & (1 << phase))) return 1;
    snprintf(msg, size, "%s refused: not allowed in the %s state", fn, hg_phase_name(phase));
    return 0;
}

/* NULL when fmi2Instantiate's arguments are acceptable; else the refusal, written into msg. */
static inline const char *hg_instantiate_refusal(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                                 const char *guid, const char *identifier, char *msg,
                                                 size_t size) {
    if (!instanceName || !instanceName[0]) {
        snprintf(msg, size, HG_API("fmi2Instantiate", "fmi3InstantiateCoSimulation") " refused: the instance name is empty");
    } else if (fmuType != fmi2CoSimulation) {
        snprintf(msg, size, HG_API("fmi2Instantiate", "fmi3InstantiateCoSimulation") " refused: %s is a co-simulation FMU (fmuType must be fmi2CoSimulation)",
                 identifier);
    } else if (!fmuGUID || strcmp(fmuGUID, guid) != 0) {
        snprintf(msg, size, HG_API("fmi2Instantiate", "fmi3InstantiateCoSimulation") " refused: " HG_API("GUID", "instantiation token") " %s is not this FMU's (%s); use the modelDescription.xml "
                 "that came with this binary", fmuGUID ? fmuGUID : "(NULL)", guid);
    } else {
        return NULL;
    }
    return msg;
}

/* NULL when fmi2SetupExperiment's times are acceptable; else the refusal, written into msg (the times
 * written by `repr`, which takes a buffer of at least 40 bytes). */
static inline const char *hg_setup_refusal(double startTime, int stopTimeDefined, double stopTime,
                                           const char *(*repr)(double, char *, size_t), char *msg, size_t size) {
    char b1[40], b2[40];
    if (!isfinite(startTime)) {
        snprintf(msg, size, HG_API("fmi2SetupExperiment", "fmi3EnterInitializationMode") " refused: start time %s is not finite", repr(startTime, b1, sizeof b1));
    } else if (stopTimeDefined && !(stopTime >= startTime)) {
        snprintf(msg, size, HG_API("fmi2SetupExperiment", "fmi3EnterInitializationMode") " refused: stop time %s is before the start time %s",
                 repr(stopTime, b1, sizeof b1), repr(startTime, b2, sizeof b2));
    } else {
        return NULL;
    }
    return msg;
}

/* `in` with every '%' doubled, into out (size > 0): the host's logger takes it as a format. */
static inline void hg_escape_percent(const char *in, char *out, size_t size) {
    size_t j = 0;
    for (size_t i = 0; in && in[i] && j + 2 < size; i++) {
        if (in[i] == '%') out[j++] = '%';
        out[j++] = in[i];
    }
    out[j] = '\0';
}

/* 1 if s is well-formed UTF-8 (FMI 2.0 strings are UTF-8): no overlong forms, surrogates or code
 * points above U+10FFFF. */
static inline int hg_utf8_ok(const char *s) {
    const unsigned char *p = (const unsigned char *)s;
    while (*p) {
        unsigned c = *p++;
        int more;
        unsigned cp, min;
        if (c < 0x80) continue;
        if ((c & 0xE0) == 0xC0) more = 1, cp = c & 0x1F, min = 0x80;
        else if ((c & 0xF0) == 0xE0) more = 2, cp = c & 0x0F, min = 0x800;
        else if ((c & 0xF8) == 0xF0) more = 3, cp = c & 0x07, min = 0x10000;
        else return 0;
        for (int i = 0; i < more; i++, p++) {
            if ((*p & 0xC0) != 0x80) return 0;
            cp = (cp << 6) | (*p & 0x3Fu);
        }
        if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return 0;
    }
    return 1;
}

/* The category of a message of `status` (FMI 2.0 section 2.1.5, the categories hgadapt declares). */
static inline const char *hg_status_category(int status) {
    static const char *const category[] = {"logStatusOK", "logStatusWarning", "logStatusDiscard",
                                           "logStatusError", "logStatusFatal", "logStatusPending"};
    return category[status >= fmi2OK && status <= fmi2Pending ? status : fmi2Error];
}

/* FNV-1a, 64 bits, continuing from h (start with HG_FNV_START): the GUID tag of a saved state. */
#define HG_FNV_START 1469598103934665603ull
static inline unsigned long long hg_fnv1a(unsigned long long h, const void *data, size_t n) {
    const unsigned char *p = (const unsigned char *)data;
    for (size_t i = 0; i < n; i++) h = (h ^ p[i]) * 1099511628211ull;
    return h;
}

#endif
