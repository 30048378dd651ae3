//! The whole service set in one process: [`Threads`] runs the actor, tracker-learner and
//! generator-learner library code as threads under the real coordinator (what the set's
//! in-process tests drive), and [`bench`] measures the set against its references
//! (`gentrack bench services`).

pub mod bench;
mod threads;

pub use threads::Threads;

#[cfg(test)]
mod tests;
