//! End-to-end tests of the `pbrl-data` binary over the committed fixtures.
//!
//! Expectations come from a second implementation: `tools/check_store.py` recomputes each
//! format's episodes with numpy / h5py / the official mcap reader and reads our stores with
//! pyarrow, polars, duckdb and mcap. The Python venv is made by `tools/setup.sh`
//! (`PBRL_PYTHON` overrides the interpreter).
mod bad_input;
mod collect_mix;
mod convert;
mod export;
mod failures;
mod lerobot;
mod memory;
mod mutation;
mod pairs;
mod query;
mod robot;
mod roundtrip;
mod util;
