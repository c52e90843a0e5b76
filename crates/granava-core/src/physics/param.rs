//! The error of a physical parameter out of its range.

/// A physical parameter of a scene outside its range; the message names the scene key
/// (`friction.mu`), the range and the value given, so a loader only adds the file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ParamError(pub String);
