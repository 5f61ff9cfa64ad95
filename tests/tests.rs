//! Integration tests: one binary driving the real `khfarm` executable in temporary folders.
//! Python oracles (tests/oracle/) provide the independent references; real objects come from
//! `../shared/data` when it exists (tests that need it say so and skip otherwise).

mod util;

mod bad_input;
mod farm;
mod generate;
mod infer;
mod inspect;
mod scan;
mod serve;
mod store;
mod train;
