//! The offline agents, one file each, all implementing [`crate::agent::Agent`]:
//! * [`pvo`]: PVO, Q by the value alignment loss (paper §3.4);
//! * [`iql`]: IQL, the paper's baseline, Q by the TD loss;
//! * [`expectile_awr`]: what the two share (twin Q and target, expectile V, AWR policy).
pub mod expectile_awr;
pub mod iql;
pub mod pvo;
