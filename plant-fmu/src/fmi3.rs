//! FMI 3.0 co-simulation interface (`fmi3Functions.h`): the functions an importer calls, over
//! [`crate::Model`]. Functions of interfaces the FMU does not declare (Model Exchange, Scheduled
//! Execution, clocks, FMU state, derivatives) return `fmi3Error` and log why.

use std::ffi::{CStr, CString, c_char, c_void};

use crate::Model;
use crate::vars;

type Status = i32;
const OK: Status = 0;
const ERROR: Status = 3;

type LogMessage = unsafe extern "C" fn(*mut c_void, Status, *const c_char, *const c_char);

struct Instance {
    model: Model,
    env: *mut c_void,
    log: Option<LogMessage>,
}

impl Instance {
    fn log_error(&self, msg: &str) {
        if let Some(f) = self.log {
            let m = CString::new(msg.replace('\0', " ")).unwrap_or_default();
            // SAFETY: the callback the importer gave at instantiation, with its environment.
            unsafe { f(self.env, ERROR, c"logStatusError".as_ptr(), m.as_ptr()) };
        }
    }

    fn status(&self, r: Result<(), String>) -> Status {
        match r {
            Ok(()) => OK,
            Err(e) => {
                self.log_error(&e);
                ERROR
            }
        }
    }
}

/// # Safety
/// `p` is null or an instance this library created and has not freed.
unsafe fn inst<'a>(p: *mut c_void) -> Option<&'a mut Instance> {
    // SAFETY: per the function's contract.
    unsafe { (p as *mut Instance).as_mut() }
}

fn cstr(p: *const c_char) -> Option<String> {
    // SAFETY: the importer passes NUL-terminated strings or null (FMI 3.0 §2.2.3).
    (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
}

#[unsafe(no_mangle)]
extern "C" fn fmi3GetVersion() -> *const c_char {
    c"3.0".as_ptr()
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3SetDebugLogging(
    instance: *mut c_void,
    _logging_on: bool,
    _n: usize,
    _categories: *const *const c_char,
) -> Status {
    // Errors are always logged (they are what an importer needs to see); there is nothing else.
    // SAFETY: an instance of ours (FMI 3.0 calling sequence).
    if unsafe { inst(instance) }.is_some() {
        OK
    } else {
        ERROR
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3InstantiateCoSimulation(
    _name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    event_mode_used: bool,
    _early_return_allowed: bool,
    _required: *const u32,
    _n_required: usize,
    env: *mut c_void,
    log: Option<LogMessage>,
    _intermediate_update: *mut c_void,
) -> *mut c_void {
    let fail = |msg: String| {
        if let Some(f) = log {
            let m = CString::new(msg).unwrap_or_default();
            // SAFETY: the importer's callback.
            unsafe { f(env, ERROR, c"logStatusError".as_ptr(), m.as_ptr()) };
        }
        std::ptr::null_mut()
    };
    if event_mode_used {
        return fail("this FMU has no event mode (hasEventMode=false)".into());
    }
    let Some(dir) = cstr(resource_path) else {
        return fail("no resource path: the mode and parameters are in the FMU's resources".into());
    };
    let dir = std::path::PathBuf::from(dir);
    let want = std::fs::read_to_string(dir.join(vars::TOKEN_RESOURCE)).unwrap_or_default();
    if cstr(token).unwrap_or_default() != want.trim() {
        return fail(format!(
            "instantiation token {:?} is not this FMU's {:?}",
            cstr(token).unwrap_or_default(),
            want.trim()
        ));
    }
    match Model::from_resources(&dir) {
        Ok(model) => Box::into_raw(Box::new(Instance { model, env, log })) as *mut c_void,
        Err(e) => fail(e),
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3FreeInstance(instance: *mut c_void) {
    if !instance.is_null() {
        // SAFETY: created by Box::into_raw in fmi3InstantiateCoSimulation, freed once.
        drop(unsafe { Box::from_raw(instance as *mut Instance) });
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3EnterInitializationMode(
    instance: *mut c_void,
    _tolerance_defined: bool,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: bool,
    _stop_time: f64,
) -> Status {
    // SAFETY: an instance of ours.
    let Some(i) = (unsafe { inst(instance) }) else {
        return ERROR;
    };
    let r = if start_time == 0.0 {
        Ok(())
    } else {
        Err(format!("start time {start_time} s: the plant starts at 0"))
    };
    i.status(r)
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3ExitInitializationMode(instance: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    let Some(i) = (unsafe { inst(instance) }) else {
        return ERROR;
    };
    let r = i.model.exit_initialization();
    i.status(r)
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3Terminate(instance: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    if unsafe { inst(instance) }.is_some() {
        OK
    } else {
        ERROR
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3Reset(instance: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    match unsafe { inst(instance) } {
        Some(i) => {
            i.model.reset();
            OK
        }
        None => ERROR,
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3GetFloat64(
    instance: *mut c_void,
    vrs: *const u32,
    n_vrs: usize,
    values: *mut f64,
    n_values: usize,
) -> Status {
    // SAFETY: an instance of ours; arrays of the lengths given (scalars: equal).
    match unsafe { inst(instance) } {
        Some(i) if n_vrs == n_values => {
            let r = unsafe { crate::get_into(&i.model, vrs, values, n_vrs) };
            i.status(r)
        }
        Some(i) => i.status(Err(
            "fmi3GetFloat64: nValues must equal nValueReferences (scalars only)".into(),
        )),
        None => ERROR,
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3SetFloat64(
    instance: *mut c_void,
    vrs: *const u32,
    n_vrs: usize,
    values: *const f64,
    n_values: usize,
) -> Status {
    // SAFETY: an instance of ours; arrays of the lengths given (scalars: equal).
    match unsafe { inst(instance) } {
        Some(i) if n_vrs == n_values => {
            let r = unsafe { crate::set_from(&mut i.model, vrs, values, n_vrs) };
            i.status(r)
        }
        Some(i) => i.status(Err(
            "fmi3SetFloat64: nValues must equal nValueReferences (scalars only)".into(),
        )),
        None => ERROR,
    }
}

#[unsafe(no_mangle)]
#[allow(clippy::too_many_arguments)]
unsafe extern "C" fn fmi3DoStep(
    instance: *mut c_void,
    t: f64,
    h: f64,
    _no_set_state_prior: bool,
    event_handling_needed: *mut bool,
    terminate_simulation: *mut bool,
    early_return: *mut bool,
    last_successful_time: *mut f64,
) -> Status {
    // SAFETY: an instance of ours.
    let Some(i) = (unsafe { inst(instance) }) else {
        return ERROR;
    };
    let r = i.model.do_step(t, h);
    // SAFETY: output arguments the importer provides (FMI 3.0: non-null).
    unsafe {
        for p in [event_handling_needed, terminate_simulation, early_return] {
            if !p.is_null() {
                *p = false;
            }
        }
        if !last_successful_time.is_null() {
            *last_successful_time = i.model.t_s;
        }
    }
    i.status(r)
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi3EnterStepMode(instance: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    if unsafe { inst(instance) }.is_some() {
        OK
    } else {
        ERROR
    }
}

#[unsafe(no_mangle)]
extern "C" fn fmi3InstantiateModelExchange() -> *mut c_void {
    std::ptr::null_mut()
}

#[unsafe(no_mangle)]
extern "C" fn fmi3InstantiateScheduledExecution() -> *mut c_void {
    std::ptr::null_mut()
}

// What the FMU does not support answers fmi3Error. These take no parameters: each is called with
// its standard signature (all arguments in registers or on the caller's stack under the C
// calling convention, which the caller cleans up), and the status they return is an int like
// every fmi3Status function's; they log nothing, as they cannot see their instance.
macro_rules! unsupported {
    ($($name:ident),* $(,)?) => {
        $(
            #[unsafe(no_mangle)]
            extern "C" fn $name() -> Status {
                ERROR
            }
        )*
    };
}

unsupported!(
    fmi3EnterEventMode,
    fmi3EnterConfigurationMode,
    fmi3ExitConfigurationMode,
    fmi3GetFloat32,
    fmi3GetInt8,
    fmi3GetUInt8,
    fmi3GetInt16,
    fmi3GetUInt16,
    fmi3GetInt32,
    fmi3GetUInt32,
    fmi3GetInt64,
    fmi3GetUInt64,
    fmi3GetBoolean,
    fmi3GetString,
    fmi3GetBinary,
    fmi3GetClock,
    fmi3SetFloat32,
    fmi3SetInt8,
    fmi3SetUInt8,
    fmi3SetInt16,
    fmi3SetUInt16,
    fmi3SetInt32,
    fmi3SetUInt32,
    fmi3SetInt64,
    fmi3SetUInt64,
    fmi3SetBoolean,
    fmi3SetString,
    fmi3SetBinary,
    fmi3SetClock,
    fmi3GetNumberOfVariableDependencies,
    fmi3GetVariableDependencies,
    fmi3GetFMUState,
    fmi3SetFMUState,
    fmi3FreeFMUState,
    fmi3SerializedFMUStateSize,
    fmi3SerializeFMUState,
    fmi3DeserializeFMUState,
    fmi3GetDirectionalDerivative,
    fmi3GetAdjointDerivative,
    fmi3GetIntervalDecimal,
    fmi3GetIntervalFraction,
    fmi3GetShiftDecimal,
    fmi3GetShiftFraction,
    fmi3SetIntervalDecimal,
    fmi3SetIntervalFraction,
    fmi3SetShiftDecimal,
    fmi3SetShiftFraction,
    fmi3EvaluateDiscreteStates,
    fmi3UpdateDiscreteStates,
    fmi3EnterContinuousTimeMode,
    fmi3CompletedIntegratorStep,
    fmi3SetTime,
    fmi3SetContinuousStates,
    fmi3GetContinuousStateDerivatives,
    fmi3GetEventIndicators,
    fmi3GetContinuousStates,
    fmi3GetNominalsOfContinuousStates,
    fmi3GetNumberOfEventIndicators,
    fmi3GetNumberOfContinuousStates,
    fmi3GetOutputDerivatives,
    fmi3ActivateModelPartition,
);
