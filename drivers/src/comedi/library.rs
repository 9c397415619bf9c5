//! libcomedi, loaded at run time with `dlopen` (through `libloading`), so the
//! project builds and tests without it and a machine that lacks it gets one
//! clear sentence naming Debian's `libcomedi0` package.
//!
//! Every function here is a plain pointer to the comedilib function of the
//! same name; their signatures are those of `comedilib.h` (checked by
//! `tests/comedi_layout.rs`).

use std::ffi::CStr;
use std::os::raw::{c_char, c_double, c_int, c_uint};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use super::error::ComediError;
use super::ffi::*;

/// The soname Debian's `libcomedi0` package installs (`/usr/lib/libcomedi.so.0`).
pub const LIBCOMEDI_SONAME: &str = "libcomedi.so.0";
/// The environment variable that, when set, names the library file to load instead.
pub const LIBCOMEDI_ENV: &str = "MAGLEV_LIBCOMEDI";

macro_rules! comedilib {
    ($( $(#[$doc:meta])* fn $name:ident ( $($arg:ty),* ) $(-> $ret:ty)? ; )*) => {
        /// The loaded libcomedi: one function pointer per comedilib function used.
        pub struct Comedilib {
            path: PathBuf,
            _lib: libloading::Library,
            $( $(#[$doc])* pub $name: unsafe extern "C" fn($($arg),*) $(-> $ret)?, )*
        }

        impl Comedilib {
            /// Loads libcomedi from `path` (a soname or a file) and resolves every symbol.
            pub fn load_from(path: &Path) -> Result<Self, ComediError> {
                // SAFETY: loading libcomedi runs only its (trivial) ELF constructors.
                let lib = unsafe { libloading::Library::new(path.as_os_str()) }.map_err(|e| {
                    ComediError::LibraryMissing { library: path.display().to_string(), reason: e.to_string() }
                })?;
                $(
                    // SAFETY: the symbol is the comedilib function with the C signature
                    // written above, as declared in comedilib.h.
                    let $name = unsafe {
                        *lib.get::<unsafe extern "C" fn($($arg),*) $(-> $ret)?>(
                            concat!(stringify!($name), "\0").as_bytes(),
                        )
                        .map_err(|e| ComediError::SymbolMissing {
                            library: path.display().to_string(),
                            symbol: stringify!($name),
                            reason: e.to_string(),
                        })?
                    };
                )*
                let me = Self { path: path.to_path_buf(), _lib: lib, $($name,)* };
                // SAFETY: plain setters of libcomedi's global state.
                unsafe {
                    // Errors are reported by this crate, in one sentence, not printed by libcomedi.
                    (me.comedi_loglevel)(0);
                    // comedi_to_phys returns the rail value, not NaN, for codes 0 and maxdata,
                    // as the project's own conversion does (the sensor bands reject rails).
                    (me.comedi_set_global_oor_behavior)(COMEDI_OOR_NUMBER);
                }
                Ok(me)
            }
        }
    };
}

comedilib! {
    fn comedi_open(*const c_char) -> *mut comedi_t;
    fn comedi_close(*mut comedi_t) -> c_int;
    fn comedi_loglevel(c_int) -> c_int;
    fn comedi_errno() -> c_int;
    fn comedi_strerror(c_int) -> *const c_char;
    fn comedi_fileno(*mut comedi_t) -> c_int;
    fn comedi_set_global_oor_behavior(c_int) -> c_int;
    fn comedi_get_n_subdevices(*mut comedi_t) -> c_int;
    fn comedi_get_version_code(*mut comedi_t) -> c_int;
    fn comedi_get_driver_name(*mut comedi_t) -> *const c_char;
    fn comedi_get_board_name(*mut comedi_t) -> *const c_char;
    fn comedi_get_subdevice_type(*mut comedi_t, c_uint) -> c_int;
    fn comedi_get_subdevice_flags(*mut comedi_t, c_uint) -> c_int;
    fn comedi_get_n_channels(*mut comedi_t, c_uint) -> c_int;
    fn comedi_get_maxdata(*mut comedi_t, c_uint, c_uint) -> lsampl_t;
    fn comedi_get_n_ranges(*mut comedi_t, c_uint, c_uint) -> c_int;
    fn comedi_get_range(*mut comedi_t, c_uint, c_uint, c_uint) -> *mut comedi_range;
    fn comedi_do_insnlist(*mut comedi_t, *mut comedi_insnlist) -> c_int;
    fn comedi_do_insn(*mut comedi_t, *mut comedi_insn) -> c_int;
    fn comedi_dio_config(*mut comedi_t, c_uint, c_uint, c_uint) -> c_int;
    fn comedi_to_phys(lsampl_t, *mut comedi_range, lsampl_t) -> c_double;
    fn comedi_from_phys(c_double, *mut comedi_range, lsampl_t) -> lsampl_t;
    fn comedi_get_cmd_generic_timed(*mut comedi_t, c_uint, *mut comedi_cmd, c_uint, c_uint) -> c_int;
    fn comedi_command_test(*mut comedi_t, *mut comedi_cmd) -> c_int;
    fn comedi_command(*mut comedi_t, *mut comedi_cmd) -> c_int;
    fn comedi_cancel(*mut comedi_t, c_uint) -> c_int;
    fn comedi_get_buffer_size(*mut comedi_t, c_uint) -> c_int;
    fn comedi_get_default_calibration_path(*mut comedi_t) -> *mut c_char;
    fn comedi_parse_calibration_file(*const c_char) -> *mut comedi_calibration_t;
    fn comedi_cleanup_calibration(*mut comedi_calibration_t);
    fn comedi_get_softcal_converter(c_uint, c_uint, c_uint, c_int, *const comedi_calibration_t, *mut comedi_polynomial_t) -> c_int;
    fn comedi_to_physical(lsampl_t, *const comedi_polynomial_t) -> c_double;
    fn comedi_from_physical(c_double, *const comedi_polynomial_t) -> lsampl_t;
}

// SAFETY: the struct holds only function pointers and the library handle;
// libcomedi's functions are safe to call from any thread on distinct devices.
unsafe impl Send for Comedilib {}
unsafe impl Sync for Comedilib {}

impl std::fmt::Debug for Comedilib {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Comedilib")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl Comedilib {
    /// The library this process uses: `$MAGLEV_LIBCOMEDI` if set, else
    /// `libcomedi.so.0` from the loader's search path. Loaded once.
    pub fn shared() -> Result<Arc<Self>, ComediError> {
        static LIB: OnceLock<Result<Arc<Comedilib>, ComediError>> = OnceLock::new();
        LIB.get_or_init(|| {
            let path = std::env::var_os(LIBCOMEDI_ENV)
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from(LIBCOMEDI_SONAME));
            Self::load_from(&path).map(Arc::new)
        })
        .clone()
    }

    /// The file or soname this library was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `comedi_strerror(comedi_errno())`: the last error of this thread, as text.
    pub fn last_error(&self) -> &'static str {
        // SAFETY: comedi_strerror returns a pointer to a static string table entry.
        unsafe { cstr_static((self.comedi_strerror)((self.comedi_errno)())) }
    }
}

/// A C string with static storage (libcomedi's names and error strings) as `&str`.
///
/// # Safety
/// `p` is null or points to a NUL-terminated string that outlives the program's use of it.
pub(crate) unsafe fn cstr_static(p: *const c_char) -> &'static str {
    if p.is_null() {
        return "(null)";
    }
    CStr::from_ptr(p).to_str().unwrap_or("(not UTF-8)")
}
