/*
 * hg_fmi3: the FMI 3.0 co-simulation functions of every native hgadapt FMU.
 *
 * The peer of hg_fmi2.c, and built on it: this file defines HG_FMI3 and includes hg_fmi2.c,
 * whose FMI 2.0 functions then carry the hidden names hg_engine_fmi2* (HG_FN in hg_fmi2.h)
 * and name the FMI 3.0 functions in their messages (HG_API in hg_fmi2_rules.h).  Each fmi3*
 * function below checks what FMI 3.0 adds (its extra arguments: nValues, the output pointers
 * of fmi3DoStep, eventModeUsed, the required intermediate variables) and hands the rest to
 * that same code, so the two versions of an FMU have one set of checks, statuses and
 * messages, one calling sequence and one model, and compute the same numbers:
 * - fmi3EnterInitializationMode is fmi2SetupExperiment and fmi2EnterInitializationMode;
 * - Float64 is FMI 2.0's Real, Int32 its Integer; a Boolean is passed as fmi3Boolean;
 *   every variable is a scalar, so nValues must equal nValueReferences;
 * - a refused fmi3DoStep returns fmi3Discard with *terminateSimulation = fmi3True (the
 *   refusal would recur on a retry; fmi2GetBooleanStatus(fmi2Terminated) in FMI 2.0) and
 *   *lastSuccessfulTime the time the FMU stayed at;
 * - the state is tagged by the instantiation token (HG_GUID holds it in an FMI 3.0 FMU);
 * - what this FMU does not have (event mode, clocks, model exchange, scheduled execution,
 *   configuration mode, derivatives, variables of the other types) is refused with
 *   fmi3Error and a message naming the function and the reason.
 */
#define HG_FMI3 1
#include "hg_fmi2.c"

/* The statuses have the same numbers in both versions (OK .. Fatal; the engine never answers Pending). */
static fmi3Status status3(fmi2Status s) {
    switch (s) {
    case fmi2OK: return fmi3OK;
    case fmi2Warning: return fmi3Warning;
    case fmi2Discard: return fmi3Discard;
    case fmi2Fatal: return fmi3Fatal;
    default: return fmi3Error;
    }
}

#define INSTANCE3(instance)                                                        \
    hg_instance *inst = (hg_instance *)(instance);                                 \
    if (!inst) return fmi3Error

#define ARRAY3(ptr, count, fn, what)                                               \
    if ((count) > 0 && !(ptr)) {                                                   \
        hg_log(inst, fmi2Error, "%s refused: %s is NULL", fn, what);               \
        return fmi3Error;                                                          \
    }

/* Every variable is a scalar: one value per value reference. */
static int counts_ok(hg_instance *inst, const char *fn, size_t nvr, size_t nValues) {
    if (nValues == nvr) return 1;
    hg_log(inst, fmi2Error, "%s refused: %lu values for %lu value references (every variable of this FMU is a "
           "scalar)", fn, (unsigned long)nValues, (unsigned long)nvr);
    return 0;
}

/* A refusal of a function this FMU does not provide: fmi3Error with the reason. */
static fmi3Status unavailable(fmi3Instance instance, const char *fn, const char *why) {
    INSTANCE3(instance);
    hg_log(inst, fmi2Error, "%s refused: %s", fn, why);
    return fmi3Error;
}

#define NO_EVENT_MODE "this FMU has no event mode (hasEventMode is false)"
#define NO_CLOCKS "this FMU has no clocks"
#define NO_ME "this FMU is for co-simulation only (it has no ModelExchange interface)"

/* ------------------------------------------------------------ common functions */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    return status3(hg_engine_fmi2SetDebugLogging(instance, loggingOn ? fmi2True : fmi2False, nCategories, categories));
}

/* A refusal before there is an instance: through the host's callback, as an instance would log it. */
static void log_refusal(hg3_logger *logger, fmi3String instanceName, const char *fn, const char *why) {
    hg_instance probe;
    memset(&probe, 0, sizeof probe);
    probe.cb.componentEnvironment = logger;
    snprintf(probe.name, sizeof probe.name, "%s", instanceName ? instanceName : "?");
    hg_log(&probe, fmi2Error, "%s refused: %s", fn, why);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    hg3_logger logger = {instanceEnvironment, logMessage};
    log_refusal(&logger, instanceName, "fmi3InstantiateModelExchange", NO_ME);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    hg3_logger logger = {instanceEnvironment, logMessage};
    log_refusal(&logger, instanceName, "fmi3InstantiateScheduledExecution",
                "this FMU is for co-simulation only (it has no ScheduledExecution interface)");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)earlyReturnAllowed;         /* allowed, never done: every step ends where it was asked to */
    (void)intermediateUpdate;         /* never called: no intermediate variables */
    (void)requiredIntermediateVariables;
    hg3_logger *logger = (hg3_logger *)calloc(1, sizeof *logger);
    if (!logger) return NULL;
    logger->env = instanceEnvironment;
    logger->log = logMessage;
    const char *fn = "fmi3InstantiateCoSimulation";
    if (eventModeUsed) {
        log_refusal(logger, instanceName, fn, "eventModeUsed is true, but " NO_EVENT_MODE);
        free(logger);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        log_refusal(logger, instanceName, fn, "this FMU provides no intermediate variables "
                    "(providesIntermediateUpdate is false)");
        free(logger);
        return NULL;
    }
    fmi2CallbackFunctions cb;
    memset(&cb, 0, sizeof cb);
    cb.componentEnvironment = logger;
    fmi2Component c = hg_engine_fmi2Instantiate(instanceName, fmi2CoSimulation, instantiationToken, resourcePath, &cb,
                                                visible ? fmi2True : fmi2False, loggingOn ? fmi2True : fmi2False);
    if (!c) free(logger);
    return c;
}

void fmi3FreeInstance(fmi3Instance instance) {
    hg_instance *inst = (hg_instance *)instance;
    if (!inst) return;
    void *logger = inst->cb.componentEnvironment;
    hg_engine_fmi2FreeInstance(inst);
    free(logger);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    INSTANCE3(instance);
    fmi2Status s = hg_engine_fmi2SetupExperiment(inst, toleranceDefined ? fmi2True : fmi2False, tolerance, startTime,
                                                 stopTimeDefined ? fmi2True : fmi2False, stopTime);
    if (s != fmi2OK) return status3(s);
    return status3(hg_engine_fmi2EnterInitializationMode(inst));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    return status3(hg_engine_fmi2ExitInitializationMode(instance));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return unavailable(instance, "fmi3EnterEventMode", NO_EVENT_MODE);
}

fmi3Status fmi3Terminate(fmi3Instance instance) { return status3(hg_engine_fmi2Terminate(instance)); }

fmi3Status fmi3Reset(fmi3Instance instance) { return status3(hg_engine_fmi2Reset(instance)); }

/* ------------------------------------------------------------ value transfer */

/* time, the independent variable (hgadapt/native/fmi3.py, TIME_VR): read as the FMU's time, never set. */
#define HG_TIME_VR 1000000u

static size_t time_refs(const fmi3ValueReference vr[], size_t nvr) {
    size_t n = 0;
    for (size_t i = 0; vr && i < nvr; i++) n += vr[i] == HG_TIME_VR;
    return n;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    INSTANCE3(instance);
    const char *fn = "fmi3GetFloat64";
    if (!counts_ok(inst, fn, nValueReferences, nValues)) return fmi3Error;
    size_t nt = time_refs(valueReferences, nValueReferences);
    if (nt == 0)
        return status3(hg_engine_fmi2GetReal(inst, (const fmi2ValueReference *)valueReferences, nValueReferences,
                                             values));
    ARRAY3(values, nValueReferences, fn, "the value array");
    /* the other references in one call (which checks them and the calling sequence), then time */
    size_t n = nValueReferences - nt;
    fmi2ValueReference *vr = (fmi2ValueReference *)calloc(n ? n : 1, sizeof *vr);
    double *got = (double *)calloc(n ? n : 1, sizeof *got);
    if (!vr || !got) {
        free(vr);
        free(got);
        hg_log(inst, fmi2Error, "%s: out of memory", fn);
        return fmi3Error;
    }
    for (size_t i = 0, j = 0; i < nValueReferences; i++)
        if (valueReferences[i] != HG_TIME_VR) vr[j++] = valueReferences[i];
    fmi2Status s = hg_engine_fmi2GetReal(inst, vr, n, got);
    if (s == fmi2OK || s == fmi2Warning)
        for (size_t i = 0, j = 0; i < nValueReferences; i++)
            values[i] = valueReferences[i] == HG_TIME_VR ? hg_time(inst) : got[j++];
    free(vr);
    free(got);
    return status3(s);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    INSTANCE3(instance);
    if (!counts_ok(inst, "fmi3SetFloat64", nValueReferences, nValues)) return fmi3Error;
    if (time_refs(valueReferences, nValueReferences)) {
        hg_log(inst, fmi2Error, "fmi3SetFloat64: value reference %u (time) is the independent variable; it cannot "
               "be set", HG_TIME_VR);
        return fmi3Error;
    }
    return status3(hg_engine_fmi2SetReal(inst, (const fmi2ValueReference *)valueReferences, nValueReferences, values));
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    INSTANCE3(instance);
    if (!counts_ok(inst, "fmi3GetInt32", nValueReferences, nValues)) return fmi3Error;
    return status3(hg_engine_fmi2GetInteger(inst, (const fmi2ValueReference *)valueReferences, nValueReferences,
                                            (fmi2Integer *)values));
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    INSTANCE3(instance);
    if (!counts_ok(inst, "fmi3SetInt32", nValueReferences, nValues)) return fmi3Error;
    return status3(hg_engine_fmi2SetInteger(inst, (const fmi2ValueReference *)valueReferences, nValueReferences,
                                            (const fmi2Integer *)values));
}

/* fmi3Boolean is a bool, fmi2Boolean an int: through a buffer of ints (nothing is written on a refusal). */
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    INSTANCE3(instance);
    const char *fn = "fmi3GetBoolean";
    if (!counts_ok(inst, fn, nValueReferences, nValues)) return fmi3Error;
    ARRAY3(values, nValueReferences, fn, "the value array");
    fmi2Boolean *buf = (fmi2Boolean *)calloc(nValueReferences ? nValueReferences : 1, sizeof *buf);
    if (!buf) {
        hg_log(inst, fmi2Error, "%s: out of memory", fn);
        return fmi3Error;
    }
    fmi2Status s = hg_engine_fmi2GetBoolean(inst, (const fmi2ValueReference *)valueReferences, nValueReferences, buf);
    if (s == fmi2OK || s == fmi2Warning)
        for (size_t i = 0; i < nValueReferences; i++) values[i] = buf[i] != fmi2False;
    free(buf);
    return status3(s);
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues) {
    INSTANCE3(instance);
    const char *fn = "fmi3SetBoolean";
    if (!counts_ok(inst, fn, nValueReferences, nValues)) return fmi3Error;
    ARRAY3(values, nValueReferences, fn, "the value array");
    fmi2Boolean *buf = (fmi2Boolean *)calloc(nValueReferences ? nValueReferences : 1, sizeof *buf);
    if (!buf) {
        hg_log(inst, fmi2Error, "%s: out of memory", fn);
        return fmi3Error;
    }
    for (size_t i = 0; i < nValueReferences; i++) buf[i] = values[i] ? fmi2True : fmi2False;
    fmi2Status s = hg_engine_fmi2SetBoolean(inst, (const fmi2ValueReference *)valueReferences, nValueReferences, buf);
    free(buf);
    return status3(s);
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         fmi3String values[], size_t nValues) {
    INSTANCE3(instance);
    if (!counts_ok(inst, "fmi3GetString", nValueReferences, nValues)) return fmi3Error;
    return status3(hg_engine_fmi2GetString(inst, (const fmi2ValueReference *)valueReferences, nValueReferences, values));
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const fmi3String values[], size_t nValues) {
    INSTANCE3(instance);
    if (!counts_ok(inst, "fmi3SetString", nValueReferences, nValues)) return fmi3Error;
    return status3(hg_engine_fmi2SetString(inst, (const fmi2ValueReference *)valueReferences, nValueReferences, values));
}

/* A type this FMU has no variable of: the checks of any get or set, then every reference refused by
 * what it is (unknown, or a variable of another type).  With no reference the call does nothing: OK. */
static fmi3Status other_type(fmi3Instance instance, const char *fn, const char *type, int set,
                             const fmi3ValueReference vr[], size_t nvr, const void *values) {
    INSTANCE3(instance);
    ARRAY3(vr, nvr, fn, "the value reference array");
    ARRAY3(values, nvr, fn, "the value array");
    if (!allowed(inst, fn, set ? HG_SEQ_SET_VALUES : HG_SEQ_GET_VALUES)) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    int i = position_of(inst, vr[0]);
    if (i < 0)
        hg_log(inst, fmi2Error, "%s: unknown value reference %u", fn, (unsigned)vr[0]);
    else
        hg_log(inst, fmi2Error, "%s: value reference %u (%s) is a %s variable, not a%s %s (this FMU has no %s "
               "variables)", fn, (unsigned)vr[0], HG_VARIABLES[i].name, TYPE_NAME[HG_VARIABLES[i].type],
               type[0] == 'I' || type[0] == 'U' ? "n" : "", type, type);
    return fmi3Error;
}

#define OTHER_TYPE(NAME, TYPE, CTYPE)                                                                          \
    fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],               \
                             size_t nValueReferences, CTYPE values[], size_t nValues) {                       \
        INSTANCE3(instance);                                                                                   \
        if (!counts_ok(inst, "fmi3Get" #NAME, nValueReferences, nValues)) return fmi3Error;                   \
        return other_type(instance, "fmi3Get" #NAME, TYPE, 0, valueReferences, nValueReferences, values);     \
    }                                                                                                          \
    fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],               \
                             size_t nValueReferences, const CTYPE values[], size_t nValues) {                 \
        INSTANCE3(instance);                                                                                   \
        if (!counts_ok(inst, "fmi3Set" #NAME, nValueReferences, nValues)) return fmi3Error;                   \
        return other_type(instance, "fmi3Set" #NAME, TYPE, 1, valueReferences, nValueReferences, values);     \
    }

OTHER_TYPE(Float32, "Float32", fmi3Float32)
OTHER_TYPE(Int8, "Int8", fmi3Int8)
OTHER_TYPE(UInt8, "UInt8", fmi3UInt8)
OTHER_TYPE(Int16, "Int16", fmi3Int16)
OTHER_TYPE(UInt16, "UInt16", fmi3UInt16)
OTHER_TYPE(UInt32, "UInt32", fmi3UInt32)
OTHER_TYPE(Int64, "Int64", fmi3Int64)
OTHER_TYPE(UInt64, "UInt64", fmi3UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    INSTANCE3(instance);
    ARRAY3(valueSizes, nValueReferences, "fmi3GetBinary", "the value size array");
    if (!counts_ok(inst, "fmi3GetBinary", nValueReferences, nValues)) return fmi3Error;
    return other_type(instance, "fmi3GetBinary", "Binary", 0, valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    INSTANCE3(instance);
    ARRAY3(valueSizes, nValueReferences, "fmi3SetBinary", "the value size array");
    if (!counts_ok(inst, "fmi3SetBinary", nValueReferences, nValues)) return fmi3Error;
    return other_type(instance, "fmi3SetBinary", "Binary", 1, valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    return other_type(instance, "fmi3GetClock", "Clock", 0, valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    return other_type(instance, "fmi3SetClock", "Clock", 1, valueReferences, nValueReferences, values);
}

/* ------------------------------------------------------- dependencies, derivatives */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    return unavailable(instance, "fmi3GetNumberOfVariableDependencies",
                       "the dependencies are in modelDescription.xml (providesPerElementDependencies is false)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return unavailable(instance, "fmi3GetVariableDependencies",
                       "the dependencies are in modelDescription.xml (providesPerElementDependencies is false)");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return unavailable(instance, "fmi3GetDirectionalDerivative", "providesDirectionalDerivatives is false");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return unavailable(instance, "fmi3GetAdjointDerivative", "providesAdjointDerivatives is false");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return unavailable(instance, "fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return unavailable(instance, "fmi3ExitConfigurationMode", "this FMU has no structural parameters");
}

/* ------------------------------------------------------------------ clocks */

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    (void)qualifiers;
    return unavailable(instance, "fmi3GetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return unavailable(instance, "fmi3GetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    return unavailable(instance, "fmi3GetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return unavailable(instance, "fmi3GetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    return unavailable(instance, "fmi3SetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return unavailable(instance, "fmi3SetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    return unavailable(instance, "fmi3SetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    return unavailable(instance, "fmi3SetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return unavailable(instance, "fmi3EvaluateDiscreteStates", NO_EVENT_MODE);
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate;
    (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined;
    (void)nextEventTime;
    return unavailable(instance, "fmi3UpdateDiscreteStates", NO_EVENT_MODE);
}

/* ---------------------------------------------------------- model exchange */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unavailable(instance, "fmi3EnterContinuousTimeMode", NO_ME);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return unavailable(instance, "fmi3CompletedIntegratorStep", NO_ME);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return unavailable(instance, "fmi3SetTime", NO_ME);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates;
    (void)nContinuousStates;
    return unavailable(instance, "fmi3SetContinuousStates", NO_ME);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives;
    (void)nContinuousStates;
    return unavailable(instance, "fmi3GetContinuousStateDerivatives", NO_ME);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators;
    (void)nEventIndicators;
    return unavailable(instance, "fmi3GetEventIndicators", NO_ME);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates;
    (void)nContinuousStates;
    return unavailable(instance, "fmi3GetContinuousStates", NO_ME);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    (void)nominals;
    (void)nContinuousStates;
    return unavailable(instance, "fmi3GetNominalsOfContinuousStates", NO_ME);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return unavailable(instance, "fmi3GetNumberOfEventIndicators", NO_ME);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return unavailable(instance, "fmi3GetNumberOfContinuousStates", NO_ME);
}

/* ------------------------------------------------------------- co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return unavailable(instance, "fmi3EnterStepMode", NO_EVENT_MODE " (fmi3ExitInitializationMode enters step mode)");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    return unavailable(instance, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    INSTANCE3(instance);
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        hg_log(inst, fmi2Error, "fmi3DoStep refused: eventHandlingNeeded, terminateSimulation, earlyReturn and "
               "lastSuccessfulTime must all point to variables of the host");
        return fmi3Error;
    }
    fmi2Status s = hg_engine_fmi2DoStep(inst, currentCommunicationPoint, communicationStepSize,
                                        noSetFMUStatePriorToCurrentPoint ? fmi2True : fmi2False);
    *eventHandlingNeeded = fmi3False;
    *earlyReturn = fmi3False;
    *terminateSimulation = inst->step_refused ? fmi3True : fmi3False;   /* see refuse_step in hg_fmi2.c */
    *lastSuccessfulTime = hg_time(inst);
    return status3(s);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    return unavailable(instance, "fmi3ActivateModelPartition",
                       "this FMU is for co-simulation only (it has no ScheduledExecution interface)");
}

/* ----------------------------------------------------------------- FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    return status3(hg_engine_fmi2GetFMUstate(instance, FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    return status3(hg_engine_fmi2SetFMUstate(instance, FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    return status3(hg_engine_fmi2FreeFMUstate(instance, FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    return status3(hg_engine_fmi2SerializedFMUstateSize(instance, FMUState, size));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    return status3(hg_engine_fmi2SerializeFMUstate(instance, FMUState, (fmi2Byte *)serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    return status3(hg_engine_fmi2DeSerializeFMUstate(instance, (const fmi2Byte *)serializedState, size, FMUState));
}
