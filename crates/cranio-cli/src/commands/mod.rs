//! The subcommands, one module each.

pub mod convert;
pub mod extract;
pub mod fstt;
pub mod info;
pub mod instance;
pub mod offset;
pub mod phantom;
pub mod register;
pub mod render;
