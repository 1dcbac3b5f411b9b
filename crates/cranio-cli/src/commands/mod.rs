//! The subcommands, one module each.

pub mod build;
pub mod cephalometry;
pub mod compare;
pub mod convert;
pub mod dataset;
pub mod demo;
pub mod evaluate;
pub mod extract;
pub mod fstt;
pub mod info;
pub mod instance;
pub mod offset;
pub mod phantom;
pub mod reconstruct;
pub mod register;
pub mod render;
pub mod uncertainty;
pub mod view;
