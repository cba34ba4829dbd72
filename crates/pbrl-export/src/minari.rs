//! Minari 0.5 dataset directories, as `minari.load_dataset` reads them from
//! `$MINARI_DATASETS_PATH/NAMESPACE/NAME-vN`: `data/metadata.json` (the dataset's id, sizes,
//! and Box spaces as JSON strings with infinite bounds, or `[-1, 1]` actions for Meta-World and
//! DeepMind Control) and `data/main_data.hdf5` with one group `episode_{i}` per episode,
//! `i = 0..`: `observations (T+1, obs_dim)` (the episode's observations and its last next
//! observation), `actions (T, action_dim)`, `rewards (T,)` float64, `terminations`,
//! `truncations (T,)` and, where known, `infos/success (T+1,)` (the reset entry false).
//! Each group's attributes: `id`, `total_steps`, and pbrl's `source` and `pbrl_episode_id`
//! (which `pbrl-data convert` reads back; Minari ignores them). An episode whose `next_obs[t]`
//! differs from `obs[t+1]` cannot be written and is refused.
use crate::{ends_unflagged, first_break_inside, view2, Error, ExportFormat, ExportOptions, ExportSummary, Pass, Result};
use hdf5::types::VarLenUnicode;
use ndarray::ArrayView1;
use std::path::Path;
use std::str::FromStr;

/// The minari version whose layout this writes (listed in its `supported_dataset_versions`).
pub const MINARI_VERSION: &str = "0.5.4";

/// A gymnasium Box space serialised as minari does, inside a JSON string (Python's `json`
/// reads `Infinity`; serde_json cannot write it, hence by hand).
fn box_space(dim: usize, bound: Option<f32>) -> String {
    let (lo, hi) = match bound {
        Some(b) => (format!("{:?}", -b), format!("{b:?}")),
        None => ("-Infinity".to_string(), "Infinity".to_string()),
    };
    let list = |v: &str| vec![v; dim].join(", ");
    format!(r#"{{"type": "Box", "dtype": "float32", "shape": [{dim}], "low": [{}], "high": [{}]}}"#, list(&lo), list(&hi))
}

pub(crate) fn write(pass: &mut Pass<'_>, tmp: &Path, dest: &Path, opts: &ExportOptions, has_success: bool) -> Result<ExportSummary> {
    let m = pass.manifest().clone();
    let (od, ad) = (m.obs_dim, m.action_dim);
    let dataset_id = match &opts.dataset_id {
        Some(id) => id.clone(),
        None => format!("pbrl/{}", dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()),
    };
    if !is_dataset_id(&dataset_id) {
        return Err(Error::write(dest, format!("'{dataset_id}' is not a Minari dataset id of the form [NAMESPACE/]NAME-vN (name the output NAME-v0 or pass --dataset-id)")));
    }
    let data = tmp.join("data");
    std::fs::create_dir_all(&data).map_err(|e| Error::write(&data, e))?;
    let h5path = data.join("main_data.hdf5");
    let h5 = |e: hdf5::Error| Error::write(&h5path, e);
    hdf5::silence_errors(true);
    let file = hdf5::File::create(&h5path).map_err(h5)?;
    let (mut i, mut transitions, mut unflagged, mut unknown_success) = (0u64, 0u64, 0u64, 0u64);
    let store = pass.store();
    pass.each(|ep| {
        let t = ep.len();
        if let Some(step) = first_break_inside(ep) {
            return Err(Error::Unrepresentable {
                path: store.clone(),
                format: ExportFormat::Minari.name(),
                message: format!("episode {}: next_obs at step {step} differs from obs at step {} (Minari keeps one observation sequence per episode)", ep.episode_id, step + 1),
            });
        }
        let g = file.create_group(&format!("episode_{i}")).map_err(h5)?;
        let mut observations = Vec::with_capacity((t + 1) * od);
        observations.extend_from_slice(&ep.obs);
        observations.extend_from_slice(&ep.next_obs[(t - 1) * od..]);
        g.new_dataset_builder().with_data(view2(&observations, t + 1, od, &h5path)?).create("observations").map_err(h5)?;
        g.new_dataset_builder().with_data(view2(&ep.action, t, ad, &h5path)?).create("actions").map_err(h5)?;
        let rewards: Vec<f64> = ep.reward.iter().map(|&r| f64::from(r)).collect();
        g.new_dataset_builder().with_data(ArrayView1::from(&rewards[..])).create("rewards").map_err(h5)?;
        let mut truncations = ep.truncated.clone();
        if ends_unflagged(ep) {
            truncations[t - 1] = true;
            unflagged += 1;
        }
        g.new_dataset_builder().with_data(ArrayView1::from(&ep.terminated[..])).create("terminations").map_err(h5)?;
        g.new_dataset_builder().with_data(ArrayView1::from(&truncations[..])).create("truncations").map_err(h5)?;
        if has_success {
            let mut flags = vec![false; t + 1];
            match &ep.success {
                Some(s) => flags[1..].copy_from_slice(s),
                None => unknown_success += 1,
            }
            let infos = g.create_group("infos").map_err(h5)?;
            infos.new_dataset_builder().with_data(ArrayView1::from(&flags[..])).create("success").map_err(h5)?;
        }
        g.new_attr::<i64>().create("id").and_then(|a| a.write_scalar(&(i as i64))).map_err(h5)?;
        g.new_attr::<i64>().create("total_steps").and_then(|a| a.write_scalar(&(t as i64))).map_err(h5)?;
        g.new_attr::<u64>().create("pbrl_episode_id").and_then(|a| a.write_scalar(&ep.episode_id)).map_err(h5)?;
        let source = VarLenUnicode::from_str(&ep.source).map_err(|e| Error::write(&h5path, format!("episode {}: source label: {e}", ep.episode_id)))?;
        g.new_attr::<VarLenUnicode>().create("source").and_then(|a| a.write_scalar(&source)).map_err(h5)?;
        i += 1;
        transitions += t as u64;
        Ok(())
    })?;
    file.close().map_err(h5)?;

    // Meta-World and DeepMind Control actions lie in [-1, 1]; other bounds are not known here.
    let action_bound = m.env.as_deref().filter(|e| e.starts_with("metaworld:") || e.starts_with("dmc:")).map(|_| 1.0f32);
    let mut meta = serde_json::json!({
        "dataset_id": dataset_id,
        "total_episodes": i,
        "total_steps": transitions,
        "data_format": "hdf5",
        "observation_space": box_space(od, None),
        "action_space": box_space(ad, action_bound),
        "minari_version": MINARI_VERSION,
        "algorithm_name": "pbrl-data export",
    });
    if let Some(env) = &m.env {
        meta["pbrl_env"] = serde_json::Value::String(env.clone());
    }
    let meta_path = data.join("metadata.json");
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta).expect("serialisable")).map_err(|e| Error::write(&meta_path, e))?;
    let mut dropped = Vec::new();
    if unflagged > 0 {
        dropped.push(format!("{unflagged} episodes ended with neither flag and were given a truncation at their last step"));
    }
    if unknown_success > 0 {
        dropped.push(format!("{unknown_success} episodes without success flags written as never successful"));
    }
    Ok(ExportSummary { format: ExportFormat::Minari.name(), path: String::new(), episodes: i, transitions, success: has_success, dropped })
}

/// `[NAMESPACE/]NAME-vN` as minari's `parse_dataset_id` accepts it.
fn is_dataset_id(id: &str) -> bool {
    let name = id.rsplit_once('/').map_or(id, |(ns, n)| if ns.is_empty() || ns.contains('/') { "" } else { n });
    match name.rsplit_once("-v") {
        Some((stem, v)) => !stem.is_empty() && !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit()),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_ids_are_checked_as_minari_parses_them() {
        for ok in ["pbrl/drawer-open-v0", "x-v12", "ns/a-b-c-v3"] {
            assert!(is_dataset_id(ok), "{ok}");
        }
        for bad in ["pbrl/drawer-open", "a/b/c-v0", "/x-v0", "-v0", "x-v", "x-vA"] {
            assert!(!is_dataset_id(bad), "{bad}");
        }
    }

    #[test]
    fn box_spaces_are_python_json() {
        assert_eq!(box_space(2, Some(1.0)), r#"{"type": "Box", "dtype": "float32", "shape": [2], "low": [-1.0, -1.0], "high": [1.0, 1.0]}"#);
        assert!(box_space(1, None).contains(r#""low": [-Infinity], "high": [Infinity]"#));
    }
}
