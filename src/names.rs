//! A name that is none of the choices (a model, preset, backend, proposal mode, split or part),
//! as parsed from the command line, a parameter or a config.

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown {what} `{given}` (expected {expected})")]
pub struct UnknownName {
    /// What was being named ("model", "backend", ...).
    pub what: &'static str,
    pub given: String,
    /// The choices, as a phrase.
    pub expected: String,
}

impl UnknownName {
    pub fn new(what: &'static str, given: &str, expected: impl Into<String>) -> Self {
        Self {
            what,
            given: given.into(),
            expected: expected.into(),
        }
    }
}
