//! The files each result is written to, over pipeline results: `solve`'s
//! tables, a run's and a shard's files, a reduction's tables. Commands and
//! campaigns both write through here, so the same result gives the same
//! bytes whichever wrote it.

pub mod joint_load;
pub mod run;
pub mod solve;
pub mod tables;
