//! Modal analysis over displacement series: agreement measures so far.

pub mod fit;
pub mod trac;
