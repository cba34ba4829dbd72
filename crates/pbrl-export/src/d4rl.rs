//! D4RL-style HDF5: the root datasets `observations (N, obs_dim)`, `actions (N, action_dim)`,
//! `rewards (N,)`, `next_observations (N, obs_dim)`, `terminals (N,)`, `timeouts (N,)`
//! (float32 and bool, as `d4rl.qlearning_dataset`, CORL and d3rlpy read them) and, where the
//! store has success flags, `infos/success (N,)`. An episode ends at a step with `terminals`
//! or `timeouts` set; an episode of the store that ends with neither flag gets `timeouts`,
//! or readers would join it to the next one.
use crate::{ends_unflagged, view2, Error, ExportFormat, ExportSummary, Pass, Result};
use ndarray::{s, ArrayView1};
use std::path::Path;

pub(crate) fn write(pass: &mut Pass<'_>, tmp: &Path, has_success: bool) -> Result<ExportSummary> {
    let m = pass.manifest().clone();
    let (n, od, ad) = (m.transitions as usize, m.obs_dim, m.action_dim);
    let h5 = |e: hdf5::Error| Error::write(tmp, e);
    hdf5::silence_errors(true);
    let file = hdf5::File::create(tmp).map_err(h5)?;
    let obs = file.new_dataset::<f32>().shape((n, od)).create("observations").map_err(h5)?;
    let act = file.new_dataset::<f32>().shape((n, ad)).create("actions").map_err(h5)?;
    let rew = file.new_dataset::<f32>().shape(n).create("rewards").map_err(h5)?;
    let next = file.new_dataset::<f32>().shape((n, od)).create("next_observations").map_err(h5)?;
    let term = file.new_dataset::<bool>().shape(n).create("terminals").map_err(h5)?;
    let time = file.new_dataset::<bool>().shape(n).create("timeouts").map_err(h5)?;
    let success = if has_success { Some(file.create_group("infos").map_err(h5)?.new_dataset::<bool>().shape(n).create("success").map_err(h5)?) } else { None };
    let (mut row, mut episodes, mut unflagged, mut unknown_success) = (0usize, 0u64, 0u64, 0u64);
    pass.each(|ep| {
        let (a, len) = (row, ep.len());
        let b = a + len;
        if b > n {
            return Err(Error::write(tmp, format!("the store holds more transitions than its manifest's {n}")));
        }
        obs.write_slice(view2(&ep.obs, len, od, tmp)?, s![a..b, ..]).map_err(h5)?;
        next.write_slice(view2(&ep.next_obs, len, od, tmp)?, s![a..b, ..]).map_err(h5)?;
        act.write_slice(view2(&ep.action, len, ad, tmp)?, s![a..b, ..]).map_err(h5)?;
        rew.write_slice(ArrayView1::from(&ep.reward[..]), s![a..b]).map_err(h5)?;
        term.write_slice(ArrayView1::from(&ep.terminated[..]), s![a..b]).map_err(h5)?;
        let mut timeouts = ep.truncated.clone();
        if ends_unflagged(ep) {
            timeouts[len - 1] = true;
            unflagged += 1;
        }
        time.write_slice(ArrayView1::from(&timeouts[..]), s![a..b]).map_err(h5)?;
        if let Some(ds) = &success {
            let flags = match &ep.success {
                Some(f) => f.clone(),
                None => {
                    unknown_success += 1;
                    vec![false; len]
                }
            };
            ds.write_slice(ArrayView1::from(&flags[..]), s![a..b]).map_err(h5)?;
        }
        row = b;
        episodes += 1;
        Ok(())
    })?;
    if row != n {
        return Err(Error::write(tmp, format!("the store holds {row} transitions, its manifest {n}")));
    }
    file.close().map_err(h5)?;
    let mut dropped = vec!["episode sources and ids (D4RL has no per-episode fields)".to_string()];
    if unflagged > 0 {
        dropped.push(format!("{unflagged} episodes ended with neither flag and were given a timeout at their last step"));
    }
    if unknown_success > 0 {
        dropped.push(format!("{unknown_success} episodes without success flags written as never successful"));
    }
    Ok(ExportSummary { format: ExportFormat::D4rlHdf5.name(), path: String::new(), episodes, transitions: n as u64, success: has_success, dropped })
}
