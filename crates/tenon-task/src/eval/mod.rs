//! The paper's evaluation protocol and its tables (tables 3 and 4).
//!
//! Table 3 has a row per condition: FNT, the agent without training (a freshly initialised
//! network) from the fixed start; RT, the policy under test from random starts within 4 mm; FT,
//! the policy from the fixed start. Table 4 compares a round and a rectangular peg (random
//! starts). Each row reports the average episode reward (ER), successes out of attempts with a
//! 95% Wilson interval on the rate, and the average completion steps of the successful
//! episodes.
//!
//! Three rooms, each standing on the one before: [`runner`] runs episodes (one by one, or a
//! row's episodes on threads with the same bits); [`report`] summarises and writes them;
//! [`protocol`] holds the rows and the one loop that runs them on the simulator or on a cell.

pub mod protocol;
pub mod report;
pub mod runner;

pub use protocol::{Bench, CellBench, ProtocolRun, Row, RowPolicies, RowRun, SimBench, Table};
pub use protocol::{check_on_cell, in_protocol_order, run_protocol};
pub use report::{
    EPISODES_HEADER, ProtocolReport, RowSummary, TRACES_HEADER, format_table3, format_table4,
    records_csv, summarize, traces_csv, wilson_interval,
};
pub use runner::{
    EpisodeRecord, Hooks, MakeEnv, MakePolicy, OnStep, StepTrace, StepView, Watch, run_episodes,
    run_episodes_into, run_episodes_parallel, watch_episode,
};
