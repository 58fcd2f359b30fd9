//! PyO3 bindings of `fabric-core`: convert numpy <-> slices, validate, release the GIL.
//! No algorithm lives here.

mod controller;
mod convert;
mod eef_gf;
mod fabric;
mod policy;
mod robot;
mod training;

use pyo3::prelude::*;

/// The compiled half of `ngf_rt`. Import `ngf_rt`, not this module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<robot::Robot>()?;
    m.add_class::<policy::Policy>()?;
    m.add_class::<eef_gf::EefGfPolicy>()?;
    m.add_class::<controller::Controller>()?;
    m.add_class::<controller::Command>()?;
    m.add_class::<fabric::Fabric>()?;
    m.add_class::<training::TrainingBatch>()?;
    m.add_function(wrap_pyfunction!(controller::run_loop, m)?)?;
    m.add_function(wrap_pyfunction!(policy::policy_networks, m)?)?;
    m.add_function(wrap_pyfunction!(policy::policy_kinds, m)?)?;
    m.add("UrdfError", m.py().get_type::<convert::UrdfError>())?;
    m.add(
        "PolicyFileError",
        m.py().get_type::<convert::PolicyFileError>(),
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
