//! PyO3 bindings of `fabric-core`: convert numpy <-> slices, validate, release the GIL.
//! No algorithm lives here.

mod convert;
mod robot;

use pyo3::prelude::*;

/// The compiled half of `ngf_rt`. Import `ngf_rt`, not this module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<robot::Robot>()?;
    m.add("UrdfError", m.py().get_type::<convert::UrdfError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
