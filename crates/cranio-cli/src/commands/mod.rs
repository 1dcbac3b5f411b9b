//! The subcommands, one module each.

pub mod convert;
pub mod info;
pub mod phantom;
