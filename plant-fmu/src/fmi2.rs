//! FMI 2.0 co-simulation interface (`fmi2Functions.h`) over [`crate::Model`]. The importer's
//! logger is C-variadic; messages are passed as `%s` arguments, never as the format.

use std::ffi::{CStr, CString, c_char, c_int, c_void};

use crate::Model;
use crate::vars;

type Status = c_int;
const OK: Status = 0;
const ERROR: Status = 3;
const CO_SIMULATION: c_int = 1;

type Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, ...);

/// `fmi2CallbackFunctions`.
#[repr(C)]
struct Callbacks {
    logger: Option<Logger>,
    allocate_memory: *mut c_void,
    free_memory: *mut c_void,
    step_finished: *mut c_void,
    component_environment: *mut c_void,
}

struct Instance {
    model: Model,
    name: CString,
    logger: Option<Logger>,
    env: *mut c_void,
}

impl Instance {
    fn status(&self, r: Result<(), String>) -> Status {
        match r {
            Ok(()) => OK,
            Err(e) => {
                log(self.logger, self.env, &self.name, &e);
                ERROR
            }
        }
    }
}

fn log(logger: Option<Logger>, env: *mut c_void, name: &CStr, msg: &str) {
    if let Some(f) = logger {
        let m = CString::new(msg.replace('\0', " ")).unwrap_or_default();
        // SAFETY: the importer's logger; the message goes in as a %s argument.
        unsafe {
            f(
                env,
                name.as_ptr(),
                ERROR,
                c"logStatusError".as_ptr(),
                c"%s".as_ptr(),
                m.as_ptr(),
            )
        };
    }
}

/// # Safety
/// `p` is null or an instance this library created and has not freed.
unsafe fn inst<'a>(p: *mut c_void) -> Option<&'a mut Instance> {
    // SAFETY: per the function's contract.
    unsafe { (p as *mut Instance).as_mut() }
}

fn cstr(p: *const c_char) -> Option<String> {
    // SAFETY: the importer passes NUL-terminated strings or null.
    (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
}

#[unsafe(no_mangle)]
extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[unsafe(no_mangle)]
extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2SetDebugLogging(
    c: *mut c_void,
    _on: c_int,
    _n: usize,
    _categories: *const *const c_char,
) -> Status {
    // SAFETY: an instance of ours.
    if unsafe { inst(c) }.is_some() {
        OK
    } else {
        ERROR
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2Instantiate(
    name: *const c_char,
    kind: c_int,
    guid: *const c_char,
    resource_location: *const c_char,
    callbacks: *const c_void,
    _visible: c_int,
    _logging_on: c_int,
) -> *mut c_void {
    // SAFETY: the importer's fmi2CallbackFunctions (or null).
    let cb = unsafe { (callbacks as *const Callbacks).as_ref() };
    let logger = cb.and_then(|c| c.logger);
    let env = cb.map_or(std::ptr::null_mut(), |c| c.component_environment);
    let name = CString::new(cstr(name).unwrap_or_else(|| "plant".into())).unwrap_or_default();
    let fail = |msg: String| {
        log(logger, env, &name, &msg);
        std::ptr::null_mut()
    };
    if kind != CO_SIMULATION {
        return fail("this FMU is for co-simulation only".into());
    }
    let Some(uri) = cstr(resource_location) else {
        return fail(
            "no resource location: the mode and parameters are in the FMU's resources".into(),
        );
    };
    let dir = crate::uri_to_path(&uri);
    let want = std::fs::read_to_string(dir.join(vars::TOKEN_RESOURCE)).unwrap_or_default();
    if cstr(guid).unwrap_or_default() != want.trim() {
        return fail(format!(
            "GUID {:?} is not this FMU's {:?}",
            cstr(guid).unwrap_or_default(),
            want.trim()
        ));
    }
    match Model::from_resources(&dir) {
        Ok(model) => Box::into_raw(Box::new(Instance {
            model,
            name: name.clone(),
            logger,
            env,
        })) as *mut c_void,
        Err(e) => fail(e),
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2FreeInstance(c: *mut c_void) {
    if !c.is_null() {
        // SAFETY: created by Box::into_raw in fmi2Instantiate, freed once.
        drop(unsafe { Box::from_raw(c as *mut Instance) });
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2SetupExperiment(
    c: *mut c_void,
    _tolerance_defined: c_int,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: c_int,
    _stop_time: f64,
) -> Status {
    // SAFETY: an instance of ours.
    let Some(i) = (unsafe { inst(c) }) else {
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
unsafe extern "C" fn fmi2EnterInitializationMode(c: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    if unsafe { inst(c) }.is_some() {
        OK
    } else {
        ERROR
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2ExitInitializationMode(c: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    let Some(i) = (unsafe { inst(c) }) else {
        return ERROR;
    };
    let r = i.model.exit_initialization();
    i.status(r)
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2Terminate(c: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    if unsafe { inst(c) }.is_some() {
        OK
    } else {
        ERROR
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2Reset(c: *mut c_void) -> Status {
    // SAFETY: an instance of ours.
    match unsafe { inst(c) } {
        Some(i) => {
            i.model.reset();
            OK
        }
        None => ERROR,
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2GetReal(
    c: *mut c_void,
    vrs: *const u32,
    n: usize,
    values: *mut f64,
) -> Status {
    // SAFETY: an instance of ours; arrays of n elements (fmi2GetReal's contract).
    match unsafe { inst(c) } {
        Some(i) => {
            let r = unsafe { crate::get_into(&i.model, vrs, values, n) };
            i.status(r)
        }
        None => ERROR,
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2SetReal(
    c: *mut c_void,
    vrs: *const u32,
    n: usize,
    values: *const f64,
) -> Status {
    // SAFETY: an instance of ours; arrays of n elements (fmi2SetReal's contract).
    match unsafe { inst(c) } {
        Some(i) => {
            let r = unsafe { crate::set_from(&mut i.model, vrs, values, n) };
            i.status(r)
        }
        None => ERROR,
    }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2DoStep(c: *mut c_void, t: f64, h: f64, _no_set_prior: c_int) -> Status {
    // SAFETY: an instance of ours.
    let Some(i) = (unsafe { inst(c) }) else {
        return ERROR;
    };
    let r = i.model.do_step(t, h);
    i.status(r)
}

#[unsafe(no_mangle)]
unsafe extern "C" fn fmi2GetRealStatus(c: *mut c_void, kind: c_int, value: *mut f64) -> Status {
    // SAFETY: an instance of ours; `value` points to a double (fmi2LastSuccessfulTime = 2).
    match (unsafe { inst(c) }, kind) {
        (Some(i), 2) if !value.is_null() => {
            unsafe { *value = i.model.t_s };
            OK
        }
        _ => ERROR,
    }
}

// What the FMU does not support answers fmi2Error (see fmi3.rs for why a parameterless
// function stands in for each signature).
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
    fmi2GetInteger,
    fmi2GetBoolean,
    fmi2GetString,
    fmi2SetInteger,
    fmi2SetBoolean,
    fmi2SetString,
    fmi2GetFMUstate,
    fmi2SetFMUstate,
    fmi2FreeFMUstate,
    fmi2SerializedFMUstateSize,
    fmi2SerializeFMUstate,
    fmi2DeSerializeFMUstate,
    fmi2GetDirectionalDerivative,
    fmi2SetRealInputDerivatives,
    fmi2GetRealOutputDerivatives,
    fmi2CancelStep,
    fmi2GetStatus,
    fmi2GetIntegerStatus,
    fmi2GetBooleanStatus,
    fmi2GetStringStatus,
);
