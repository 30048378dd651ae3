//! End-to-end tests of the `gentrack` binary, one module per area. They need the registry assets
//! (`deploy/setup.sh`), as the README's test command provides.

mod cli;
mod corpus;
mod cotrain;
mod hosts;
mod motions;
mod physics;
mod services;
mod terminal;
mod tracker;
