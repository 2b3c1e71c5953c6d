/* torqueshape: an FMI 3.0 co-simulation FMU of the reduced model's discrete PWA step.
 *
 * Each internal step of T seconds is z+ = A_m z + B_m u + f_m, m chosen by the lash angle
 * (the CasADi Function reduced_step, generated into reduced_step.c), with the input u held
 * over the step (zero-order hold, sampled at the step's start). The engine delay is part of
 * z (demand_delayed_1 ... d), so the FMU's outputs at t0 + k*T are the other exports' z_k.
 * fmi3DoStep accepts a communication step that is a whole number of sample times.
 *
 * The model's constants (size, work sizes, sample time, start values, token) come from
 * torqueshape_model.h, written beside this file for each export. Value references: 0 time,
 * 1 the input, 2 ... 1 + NZ the states. Everything but the fmi3 functions is static.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "torqueshape_model.h"

#define CASADI_SYMBOL_EXPORT static
#include "reduced_step.c"

typedef enum { INSTANTIATED, INITIALIZATION, STEP, TERMINATED } Phase;

typedef struct {
    char name[128];
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    fmi3Boolean logging;
    Phase phase;
    double time;
    double input;
    double z[TS_NZ];
} Instance;

static void say(const Instance *in, fmi3Status status, const char *message) {
    if (in != NULL && in->log != NULL) in->log(in->env, status, "logStatusError", message);
}

static void unsupported(fmi3Instance instance, const char *function) {
    char message[160];
    snprintf(message, sizeof message, "%s is not supported by this FMU", function);
    say((const Instance *)instance, fmi3Error, message);
}

static void start_values(Instance *in) {
    in->time = 0.0;
    in->input = TS_START_INPUT;
    memcpy(in->z, ts_start_state, sizeof in->z);
}

static int one_step(Instance *in) {
    const casadi_real *arg[TS_SZ_ARG];
    casadi_real *res[TS_SZ_RES];
    casadi_int iw[TS_SZ_IW];
    casadi_real w[TS_SZ_W];
    casadi_real next[TS_NZ];
    arg[0] = in->z;
    arg[1] = &in->input;
    res[0] = next;
    if (reduced_step(arg, res, iw, w, 0) != 0) return 1;
    for (int i = 0; i < TS_NZ; ++i) {
        if (!isfinite(next[i])) return 1;
    }
    memcpy(in->z, next, sizeof next);
    return 0;
}

FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn,
                                           size_t nCategories, const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    if (instance == NULL) return fmi3Error;
    ((Instance *)instance)->logging = loggingOn;
    return fmi3OK;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible;
    (void)loggingOn;
    if (logMessage != NULL)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "this FMU is co-simulation only");
    return NULL;
}

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables, (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    Instance probe = {0};
    probe.env = instanceEnvironment;
    probe.log = logMessage;
    if (instantiationToken == NULL || strcmp(instantiationToken, TS_TOKEN) != 0) {
        say(&probe, fmi3Error, "the instantiation token is not this FMU's");
        return NULL;
    }
    if (eventModeUsed) {
        say(&probe, fmi3Error, "this FMU has no event mode");
        return NULL;
    }
    Instance *in = calloc(1, sizeof *in);
    if (in == NULL) return NULL;
    snprintf(in->name, sizeof in->name, "%s", instanceName ? instanceName : "");
    in->env = instanceEnvironment;
    in->log = logMessage;
    in->logging = loggingOn;
    in->phase = INSTANTIATED;
    start_values(in);
    return in;
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible;
    (void)loggingOn, (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage != NULL)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "this FMU is co-simulation only");
    return NULL;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance,
                                                   fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance,
                                                   fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined,
                                                   fmi3Float64 stopTime) {
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    Instance *in = (Instance *)instance;
    if (in == NULL || in->phase != INSTANTIATED) return fmi3Error;
    in->time = startTime;
    in->phase = INITIALIZATION;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *in = (Instance *)instance;
    if (in == NULL || in->phase != INITIALIZATION) return fmi3Error;
    in->phase = STEP;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *in = (Instance *)instance;
    if (in == NULL) return fmi3Error;
    in->phase = TERMINATED;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *in = (Instance *)instance;
    if (in == NULL) return fmi3Error;
    in->phase = INSTANTIATED;
    start_values(in);
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3GetFloat64(fmi3Instance instance,
                                      const fmi3ValueReference valueReferences[],
                                      size_t nValueReferences, fmi3Float64 values[],
                                      size_t nValues) {
    Instance *in = (Instance *)instance;
    if (in == NULL || nValues != nValueReferences) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; ++i) {
        fmi3ValueReference vr = valueReferences[i];
        if (vr == 0) values[i] = in->time;
        else if (vr == 1) values[i] = in->input;
        else if (vr < 2 + TS_NZ) values[i] = in->z[vr - 2];
        else {
            say(in, fmi3Error, "fmi3GetFloat64: no such value reference");
            return fmi3Error;
        }
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3SetFloat64(fmi3Instance instance,
                                      const fmi3ValueReference valueReferences[],
                                      size_t nValueReferences, const fmi3Float64 values[],
                                      size_t nValues) {
    Instance *in = (Instance *)instance;
    if (in == NULL || nValues != nValueReferences) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; ++i) {
        fmi3ValueReference vr = valueReferences[i];
        if (vr == 1) {
            in->input = values[i];
        } else if (vr >= 2 && vr < 2 + TS_NZ && in->phase != STEP && in->phase != TERMINATED) {
            in->z[vr - 2] = values[i];  /* a start value (initial = "exact") */
        } else {
            say(in, fmi3Error, "fmi3SetFloat64: the value reference cannot be set now");
            return fmi3Error;
        }
    }
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize,
                                  fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded,
                                  fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                                  fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *in = (Instance *)instance;
    if (in == NULL || in->phase != STEP) return fmi3Error;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = in->time;
    double steps = communicationStepSize / TS_SAMPLE_TIME;
    long n = lround(steps);
    if (n < 1 || fabs(steps - (double)n) > 1e-6) {
        say(in, fmi3Error, "fmi3DoStep: the step must be a whole number of sample times");
        return fmi3Error;
    }
    if (fabs(currentCommunicationPoint - in->time) > 1e-6 * TS_SAMPLE_TIME) {
        say(in, fmi3Error, "fmi3DoStep: the communication point is not the FMU's time");
        return fmi3Error;
    }
    double start = in->time;
    for (long k = 0; k < n; ++k) {
        if (one_step(in) != 0) {
            say(in, fmi3Error, "fmi3DoStep: the step did not evaluate to finite numbers");
            return fmi3Error;
        }
        in->time = start + (double)(k + 1) * TS_SAMPLE_TIME;
        *lastSuccessfulTime = in->time;
    }
    return fmi3OK;
}

/* ---- everything else this FMU does not offer --------------------------------------------- */

FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    unsupported(instance, "fmi3EnterEventMode");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float32 values[], size_t nValues) {
    unsupported(instance, "fmi3GetFloat32");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int8 values[], size_t nValues) {
    unsupported(instance, "fmi3GetInt8");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt8 values[], size_t nValues) {
    unsupported(instance, "fmi3GetUInt8");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int16 values[], size_t nValues) {
    unsupported(instance, "fmi3GetInt16");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt16 values[], size_t nValues) {
    unsupported(instance, "fmi3GetUInt16");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
    unsupported(instance, "fmi3GetInt32");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt32 values[], size_t nValues) {
    unsupported(instance, "fmi3GetUInt32");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int64 values[], size_t nValues) {
    unsupported(instance, "fmi3GetInt64");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 values[], size_t nValues) {
    unsupported(instance, "fmi3GetUInt64");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Boolean values[], size_t nValues) {
    unsupported(instance, "fmi3GetBoolean");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3String values[], size_t nValues) {
    unsupported(instance, "fmi3GetString");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    unsupported(instance, "fmi3GetBinary");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Clock values[]) {
    unsupported(instance, "fmi3GetClock");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float32 values[], size_t nValues) {
    unsupported(instance, "fmi3SetFloat32");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int8 values[], size_t nValues) {
    unsupported(instance, "fmi3SetInt8");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt8 values[], size_t nValues) {
    unsupported(instance, "fmi3SetUInt8");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int16 values[], size_t nValues) {
    unsupported(instance, "fmi3SetInt16");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt16 values[], size_t nValues) {
    unsupported(instance, "fmi3SetUInt16");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
    unsupported(instance, "fmi3SetInt32");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt32 values[], size_t nValues) {
    unsupported(instance, "fmi3SetUInt32");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int64 values[], size_t nValues) {
    unsupported(instance, "fmi3SetInt64");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 values[], size_t nValues) {
    unsupported(instance, "fmi3SetUInt64");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Boolean values[], size_t nValues) {
    unsupported(instance, "fmi3SetBoolean");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3String values[], size_t nValues) {
    unsupported(instance, "fmi3SetString");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    unsupported(instance, "fmi3SetBinary");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Clock values[]) {
    unsupported(instance, "fmi3SetClock");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t* nDependencies) {
    unsupported(instance, "fmi3GetNumberOfVariableDependencies");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    unsupported(instance, "fmi3GetVariableDependencies");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    unsupported(instance, "fmi3GetFMUState");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    unsupported(instance, "fmi3SetFMUState");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    unsupported(instance, "fmi3FreeFMUState");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t* size) {
    unsupported(instance, "fmi3SerializedFMUStateSize");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    unsupported(instance, "fmi3SerializeFMUState");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState* FMUState) {
    unsupported(instance, "fmi3DeserializeFMUState");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    unsupported(instance, "fmi3GetDirectionalDerivative");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    unsupported(instance, "fmi3GetAdjointDerivative");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    unsupported(instance, "fmi3EnterConfigurationMode");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    unsupported(instance, "fmi3ExitConfigurationMode");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    unsupported(instance, "fmi3GetIntervalDecimal");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    unsupported(instance, "fmi3GetIntervalFraction");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[]) {
    unsupported(instance, "fmi3GetShiftDecimal");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    unsupported(instance, "fmi3GetShiftFraction");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[]) {
    unsupported(instance, "fmi3SetIntervalDecimal");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    unsupported(instance, "fmi3SetIntervalFraction");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[]) {
    unsupported(instance, "fmi3SetShiftDecimal");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    unsupported(instance, "fmi3SetShiftFraction");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    unsupported(instance, "fmi3EvaluateDiscreteStates");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate, fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged, fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime) {
    unsupported(instance, "fmi3UpdateDiscreteStates");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    unsupported(instance, "fmi3EnterContinuousTimeMode");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation) {
    unsupported(instance, "fmi3CompletedIntegratorStep");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    unsupported(instance, "fmi3SetTime");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates) {
    unsupported(instance, "fmi3SetContinuousStates");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates) {
    unsupported(instance, "fmi3GetContinuousStateDerivatives");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    unsupported(instance, "fmi3GetEventIndicators");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    unsupported(instance, "fmi3GetContinuousStates");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    unsupported(instance, "fmi3GetNominalsOfContinuousStates");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
    unsupported(instance, "fmi3GetNumberOfEventIndicators");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
    unsupported(instance, "fmi3GetNumberOfContinuousStates");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    unsupported(instance, "fmi3EnterStepMode");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    unsupported(instance, "fmi3GetOutputDerivatives");
    return fmi3Error;
}

FMI3_Export fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    unsupported(instance, "fmi3ActivateModelPartition");
    return fmi3Error;
}
