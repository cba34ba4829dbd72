//! The offline agents, one file each, all implementing [`crate::agent::Agent`]:
//! * [`pvo`]: PVO, Q by the value alignment loss (paper §3.4);
//! * [`iql`]: IQL, the paper's baseline, Q by the TD loss;
//! * [`ipl`]: IPL, no reward model: the preference likelihood through the implicit reward Q − γV;
//! * [`xql`]: XQL, V by Gumbel regression, Q by TD or (`va`) by the value alignment loss;
//! * [`td3bc`]: TD3+BC, a deterministic actor–critic, critics by TD or (`va`) by the value
//!   alignment loss with the policy-type induced reward;
//! * [`appo`]: APPO and PAC (its Algorithm 2 variant), conservative actor–critics on the
//!   policy-type induced reward, ℓ₁ or squared alignment;
//! * [`dppo`]: DPPO, no critic: the policy ranked against a preference predictor's scores of
//!   dataset windows, pulled towards the better ones' actions and pushed from the worse ones';
//! * [`expectile_awr`]: what IQL, PVO and XQL share (twin Q and target, V, AWR policy).
pub mod appo;
pub mod dppo;
pub mod expectile_awr;
pub mod iql;
pub mod ipl;
pub mod pvo;
pub mod td3bc;
pub mod xql;
