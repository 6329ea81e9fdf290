//! Typed errors: the library never panics on user input.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum Error {
    /// A setting that the method cannot run with; the message names it and the range.
    #[error("invalid parameter `{name}`: {message}")]
    InvalidParams { name: &'static str, message: String },
}
