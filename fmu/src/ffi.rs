//! The FMI 2.0 and 3.0 co-simulation functions the bench calls, as typed function pointers read
//! from the FMU's binary once, at load (`fmi2Functions.h`, `fmi3Functions.h`). Written out here
//! rather than generated: `fmi-sys` runs bindgen, which needs libclang to build the bench.

use std::ffi::{c_char, c_int, c_void};

use libloading::os::unix::{Library, RTLD_LOCAL, RTLD_NOW};

/// `fmi2Status` / `fmi3Status` (FMI 2.0 adds `fmi2Pending` = 5).
pub type RawStatus = c_int;

/// FMI 2.0 logger. The standard's is C-variadic; the bench's takes the fixed arguments only
/// (the message unformatted), which the C calling conventions of x86-64 and AArch64 Linux allow:
/// variadic arguments follow the fixed ones, which are passed as for a plain function.
pub type Fmi2Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, RawStatus, *const c_char, *const c_char);

/// `fmi2CallbackFunctions`.
#[repr(C)]
pub struct Fmi2Callbacks {
    /// Logger.
    pub logger: Option<Fmi2Logger>,
    /// calloc.
    pub allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    /// free.
    pub free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    /// Asynchronous doStep's callback (unused).
    pub step_finished: Option<unsafe extern "C" fn(*mut c_void, RawStatus)>,
    /// Passed back to the logger.
    pub component_environment: *mut c_void,
}

/// FMI 3.0 log callback.
pub type Fmi3Log = unsafe extern "C" fn(*mut c_void, RawStatus, *const c_char, *const c_char);

/// The FMI 2.0 co-simulation functions.
#[allow(missing_docs)]
pub struct Fmi2 {
    pub instantiate: unsafe extern "C" fn(
        *const c_char,
        c_int,
        *const c_char,
        *const c_char,
        *const Fmi2Callbacks,
        c_int,
        c_int,
    ) -> *mut c_void,
    pub free_instance: unsafe extern "C" fn(*mut c_void),
    pub setup_experiment:
        unsafe extern "C" fn(*mut c_void, c_int, f64, f64, c_int, f64) -> RawStatus,
    pub enter_initialization_mode: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub exit_initialization_mode: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub terminate: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub reset: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub get_real: unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut f64) -> RawStatus,
    pub set_real: unsafe extern "C" fn(*mut c_void, *const u32, usize, *const f64) -> RawStatus,
    pub do_step: unsafe extern "C" fn(*mut c_void, f64, f64, c_int) -> RawStatus,
}

/// The FMI 3.0 co-simulation functions.
#[allow(missing_docs, clippy::type_complexity)]
pub struct Fmi3 {
    pub instantiate_co_simulation: unsafe extern "C" fn(
        *const c_char,
        *const c_char,
        *const c_char,
        bool,
        bool,
        bool,
        bool,
        *const u32,
        usize,
        *mut c_void,
        Option<Fmi3Log>,
        *mut c_void,
    ) -> *mut c_void,
    pub free_instance: unsafe extern "C" fn(*mut c_void),
    pub enter_initialization_mode:
        unsafe extern "C" fn(*mut c_void, bool, f64, f64, bool, f64) -> RawStatus,
    pub exit_initialization_mode: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub terminate: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub reset: unsafe extern "C" fn(*mut c_void) -> RawStatus,
    pub get_float64:
        unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut f64, usize) -> RawStatus,
    pub set_float64:
        unsafe extern "C" fn(*mut c_void, *const u32, usize, *const f64, usize) -> RawStatus,
    pub do_step: unsafe extern "C" fn(
        *mut c_void,
        f64,
        f64,
        bool,
        *mut bool,
        *mut bool,
        *mut bool,
        *mut f64,
    ) -> RawStatus,
}

/// Opens an FMU's binary (RTLD_NOW: a missing symbol fails here, not in the loop).
pub fn open(path: &std::path::Path) -> Result<Library, String> {
    // SAFETY: loading a shared library runs its initialisers: the FMU's binary, which the user
    // chose to run.
    unsafe { Library::open(Some(path), RTLD_NOW | RTLD_LOCAL) }.map_err(|e| e.to_string())
}

macro_rules! sym {
    ($lib:expr, $name:literal) => {{
        // SAFETY: the symbol is the standard's function of that name; its type is the header's.
        let s = unsafe { $lib.get(concat!($name, "\0").as_bytes()) }
            .map_err(|e| format!("{}: {e}", $name))?;
        *s
    }};
}

impl Fmi2 {
    /// Reads the functions from `lib`.
    pub fn load(lib: &Library) -> Result<Fmi2, String> {
        Ok(Fmi2 {
            instantiate: sym!(lib, "fmi2Instantiate"),
            free_instance: sym!(lib, "fmi2FreeInstance"),
            setup_experiment: sym!(lib, "fmi2SetupExperiment"),
            enter_initialization_mode: sym!(lib, "fmi2EnterInitializationMode"),
            exit_initialization_mode: sym!(lib, "fmi2ExitInitializationMode"),
            terminate: sym!(lib, "fmi2Terminate"),
            reset: sym!(lib, "fmi2Reset"),
            get_real: sym!(lib, "fmi2GetReal"),
            set_real: sym!(lib, "fmi2SetReal"),
            do_step: sym!(lib, "fmi2DoStep"),
        })
    }
}

impl Fmi3 {
    /// Reads the functions from `lib`.
    pub fn load(lib: &Library) -> Result<Fmi3, String> {
        Ok(Fmi3 {
            instantiate_co_simulation: sym!(lib, "fmi3InstantiateCoSimulation"),
            free_instance: sym!(lib, "fmi3FreeInstance"),
            enter_initialization_mode: sym!(lib, "fmi3EnterInitializationMode"),
            exit_initialization_mode: sym!(lib, "fmi3ExitInitializationMode"),
            terminate: sym!(lib, "fmi3Terminate"),
            reset: sym!(lib, "fmi3Reset"),
            get_float64: sym!(lib, "fmi3GetFloat64"),
            set_float64: sym!(lib, "fmi3SetFloat64"),
            do_step: sym!(lib, "fmi3DoStep"),
        })
    }
}

/// What the FMU logs goes to stderr, prefixed with its instance (the process's log file).
///
/// # Safety
/// The strings are null or NUL-terminated (the FMU calls it as the standard says).
pub unsafe extern "C" fn fmi2_logger(
    _env: *mut c_void,
    name: *const c_char,
    status: RawStatus,
    category: *const c_char,
    message: *const c_char,
) {
    eprintln!(
        "FMU {} [{}] {}: {}",
        text(name),
        status_name(status),
        text(category),
        text(message)
    );
}

/// FMI 3.0's log callback (the instance environment is not used).
///
/// # Safety
/// The strings are null or NUL-terminated (the FMU calls it as the standard says).
pub unsafe extern "C" fn fmi3_logger(
    _env: *mut c_void,
    status: RawStatus,
    category: *const c_char,
    message: *const c_char,
) {
    eprintln!(
        "FMU [{}] {}: {}",
        status_name(status),
        text(category),
        text(message)
    );
}

fn text(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: the FMU passes NUL-terminated strings.
    unsafe { std::ffi::CStr::from_ptr(p) }
        .to_string_lossy()
        .into_owned()
}

fn status_name(s: RawStatus) -> &'static str {
    match s {
        0 => "OK",
        1 => "Warning",
        2 => "Discard",
        3 => "Error",
        4 => "Fatal",
        5 => "Pending",
        _ => "?",
    }
}

unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut c_void {
    // SAFETY: libc's calloc.
    unsafe { libc::calloc(n, size) }
}

unsafe extern "C" fn free(p: *mut c_void) {
    // SAFETY: memory from calloc above (the FMU's own allocations).
    unsafe { libc::free(p) }
}

impl Fmi2Callbacks {
    /// The bench's callbacks: stderr logger, libc allocation.
    pub fn bench() -> Fmi2Callbacks {
        Fmi2Callbacks {
            logger: Some(fmi2_logger),
            allocate_memory: Some(calloc),
            free_memory: Some(free),
            step_finished: None,
            component_environment: std::ptr::null_mut(),
        }
    }
}
