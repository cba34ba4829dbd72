//! Write → read → equal, for both flavours, across many row groups, chunks and part files.
use pbrl_store::{Episode, Error, StoreKind, StoreReader, StoreWriter, StoreWriterOptions};

fn episodes(n: usize, obs_dim: usize, action_dim: usize) -> Vec<Episode> {
    // A small deterministic generator (splitmix64) keeps the test free of extra crates.
    let mut state = 0x9e3779b97f4a7c15u64;
    let mut next = move || {
        state = state.wrapping_add(0x9e3779b97f4a7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    (0..n)
        .map(|i| {
            let len = 1 + (i * 37) % 90;
            let mut ep = Episode::new(3 * i as u64 + 1, format!("src{}", i % 3), obs_dim, action_dim);
            for t in 0..len {
                let o: Vec<f32> = (0..obs_dim).map(|_| next()).collect();
                let a: Vec<f32> = (0..action_dim).map(|_| next()).collect();
                let no: Vec<f32> = (0..obs_dim).map(|_| next()).collect();
                let last = t + 1 == len;
                let success = (i % 2 == 0).then_some(t % 5 == 0);
                ep.push_step(&o, &a, next(), &no, last && i % 4 == 0, last && i % 4 != 0, success);
            }
            ep
        })
        .collect()
}

fn write(path: &std::path::Path, kind: StoreKind, eps: &[Episode]) {
    let opts = StoreWriterOptions::new(5, 2).with_group_target_rows(100).with_file_target_rows(400);
    let mut w = StoreWriter::create_kind(path, kind, opts).unwrap();
    for e in eps {
        w.write_episode(e).unwrap();
    }
    let s = w.finish().unwrap();
    assert_eq!(s.episodes, eps.len() as u64);
    assert_eq!(s.transitions, eps.iter().map(|e| e.len() as u64).sum::<u64>());
}

#[test]
fn write_read_equal_both_flavours() {
    let dir = tempfile::tempdir().unwrap();
    let eps = episodes(60, 5, 2);
    for (name, kind) in [("p", StoreKind::Parquet), ("m.mcap", StoreKind::Mcap)] {
        let path = dir.path().join(name);
        write(&path, kind, &eps);
        let r = StoreReader::open(&path).unwrap();
        assert_eq!(r.kind(), kind);
        assert_eq!(r.index().len(), eps.len());
        let streamed: Vec<Episode> = r.episodes().unwrap().map(|e| e.unwrap()).collect();
        assert_eq!(streamed, eps, "{name}: streamed episodes differ");
        // random access by id, out of order
        for i in (0..eps.len()).rev().step_by(7) {
            assert_eq!(r.read_episode(eps[i].episode_id).unwrap(), eps[i], "{name}: episode {i}");
        }
        assert!(matches!(r.read_episode(2), Err(Error::NoSuchEpisode { episode_id: 2 })));
        let m = r.manifest();
        let rows = eps.iter().map(|e| e.len()).sum::<usize>() as f64;
        for j in 0..5 {
            let mean: f64 = eps.iter().flat_map(|e| e.obs.chunks(5).map(move |o| o[j] as f64)).sum::<f64>() / rows;
            assert!((m.obs_mean[j] - mean).abs() < 1e-12);
        }
        for (meta, e) in r.index().iter().zip(&eps) {
            assert_eq!(meta.success, e.success.as_ref().map(|s| s.iter().any(|&b| b)));
            assert_eq!(meta.terminated, *e.terminated.last().unwrap());
        }
    }
    // The Parquet store really spans several part files.
    let parts = std::fs::read_dir(dir.path().join("p/transitions")).unwrap().count();
    assert!(parts >= 3, "{parts} part files");
    // Row groups are encoded on worker threads and may finish out of order: the files are
    // the same bytes on every write.
    write(&dir.path().join("p2"), StoreKind::Parquet, &eps);
    for i in 0..parts {
        let name = format!("transitions/part-{i:05}.parquet");
        let (a, b) = (std::fs::read(dir.path().join("p").join(&name)).unwrap(), std::fs::read(dir.path().join("p2").join(&name)).unwrap());
        assert!(a == b, "{name} differs between two writes of the same episodes");
    }
}

#[test]
fn writer_rejects_bad_episodes_and_poisons_itself() {
    let dir = tempfile::tempdir().unwrap();
    for (name, kind) in [("p", StoreKind::Parquet), ("m.mcap", StoreKind::Mcap)] {
        let path = dir.path().join(name);
        let eps = episodes(3, 5, 2);
        let mut w = StoreWriter::create_kind(&path, kind, StoreWriterOptions::new(5, 2)).unwrap();
        w.write_episode(&eps[1]).unwrap();
        assert!(matches!(w.write_episode(&eps[0]), Err(Error::EpisodeOrder { .. })));
        assert!(matches!(w.write_episode(&eps[2]), Err(Error::Poisoned)), "a failed writer refuses more");
        assert!(w.finish().is_err());
        assert!(!path.exists(), "{name}: failed writer left an output");

        let mut w = StoreWriter::create_kind(&path, kind, StoreWriterOptions::new(4, 2)).unwrap();
        assert!(matches!(w.write_episode(&eps[0]), Err(Error::InvalidEpisode { .. })), "widths checked");
        drop(w);
        let mut nan = eps[1].clone();
        nan.action[3] = f32::INFINITY;
        let mut w = StoreWriter::create_kind(&path, kind, StoreWriterOptions::new(5, 2)).unwrap();
        match w.write_episode(&nan) {
            Err(Error::NonFinite { field: "action", step: 1, .. }) => {}
            other => panic!("{other:?}"),
        }
        drop(w);
        // Dropped without finish: nothing, not even the temporary, remains.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}

#[test]
fn reader_rejects_inconsistent_stores() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p");
    write(&path, StoreKind::Parquet, &episodes(5, 5, 2));
    let mpath = path.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).unwrap();
    std::fs::write(&mpath, text.replace("\"episodes\": 5", "\"episodes\": 6")).unwrap();
    let e = StoreReader::open(&path).err().unwrap().to_string();
    assert!(e.contains("episodes.parquet") && e.contains("manifest says 6"), "{e}");
    std::fs::write(&mpath, text.replace("\"version\": 1", "\"version\": 9")).unwrap();
    let e = StoreReader::open(&path).err().unwrap().to_string();
    assert!(e.contains("version 9"), "{e}");
    std::fs::write(&mpath, text).unwrap();
    std::fs::remove_file(path.join("transitions/part-00000.parquet")).unwrap();
    let e = StoreReader::open(&path).err().unwrap().to_string();
    assert!(e.contains("part-00000.parquet"), "{e}");
}

#[test]
fn parquet_pages_are_small_and_indexed_so_one_episode_reads_little() {
    use parquet::file::metadata::{PageIndexPolicy, ParquetMetaDataReader};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p");
    // Long episodes in big row groups: a random read must skip pages inside a group.
    let eps: Vec<Episode> = episodes(200, 5, 2).into_iter().filter(|e| e.len() > 60).take(40).collect();
    let opts = StoreWriterOptions::new(5, 2).with_group_target_rows(1500).with_file_target_rows(100_000);
    let mut w = StoreWriter::create_kind(&path, StoreKind::Parquet, opts).unwrap();
    for e in &eps {
        w.write_episode(e).unwrap();
    }
    w.finish().unwrap();
    let r = StoreReader::open(&path).unwrap();
    for i in (0..eps.len()).rev() {
        assert_eq!(r.read_episode(eps[i].episode_id).unwrap(), eps[i], "episode {i}");
    }
    // Every column chunk has an offset index, with pages of about 512 rows (the writer's
    // limit is checked after each write, so a page may run a little over, never to 1024).
    let part = std::fs::read_dir(path.join("transitions")).unwrap().next().unwrap().unwrap().path();
    let f = std::fs::File::open(&part).unwrap();
    let meta = ParquetMetaDataReader::new().with_offset_index_policy(PageIndexPolicy::Required).parse_and_finish(&f).unwrap();
    let mut multi_page_chunks = 0;
    for (g, rg) in meta.row_groups().iter().enumerate() {
        let index = meta.page_index_for_row_group(g);
        for c in 0..rg.num_columns() {
            let pages = index.page_locations(c).unwrap_or_else(|| panic!("row group {g} column {c}: no offset index"));
            let firsts: Vec<i64> = pages.iter().map(|p| p.first_row_index).collect();
            let mut bounds = firsts.clone();
            bounds.push(rg.num_rows());
            assert!(bounds.windows(2).all(|w| w[1] - w[0] < 1024), "row group {g} column {c}: pages start at {firsts:?} of {} rows", rg.num_rows());
            multi_page_chunks += usize::from(firsts.len() > 1);
        }
    }
    assert!(multi_page_chunks > 0, "row groups of 1500 rows should span several pages");
}

#[test]
fn default_chunks_are_small_for_mcap_and_row_groups_large_for_parquet() {
    let dir = tempfile::tempdir().unwrap();
    // ten 300-step episodes: MCAP chunks close at ≥ 1024 rows (4 episodes), Parquet row
    // groups at ≥ 8192 (all of them)
    let mut eps = Vec::new();
    for i in 0..10u64 {
        let mut ep = Episode::new(i, "s", 2, 1);
        for t in 0..300 {
            ep.push_step(&[t as f32, 1.0], &[0.5], 0.0, &[t as f32 + 1.0, 1.0], false, t == 299, None);
        }
        eps.push(ep);
    }
    let (m, p) = (dir.path().join("s.mcap"), dir.path().join("s"));
    for (path, kind) in [(&m, StoreKind::Mcap), (&p, StoreKind::Parquet)] {
        let mut w = StoreWriter::create_kind(path, kind, StoreWriterOptions::new(2, 1)).unwrap();
        for e in &eps {
            w.write_episode(e).unwrap();
        }
        w.finish().unwrap();
    }
    let bytes = std::fs::read(&m).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    // three transition chunks (4 + 4 + 2 episodes) and the trailing episode-summary chunk
    assert_eq!(summary.chunk_indexes.len(), 4, "{:?}", summary.chunk_indexes.iter().map(|c| c.message_start_time).collect::<Vec<_>>());
    let r = StoreReader::open(&p).unwrap();
    assert_eq!(r.read_episode(7).unwrap(), eps[7]);
    let part = std::fs::read_dir(p.join("transitions")).unwrap().next().unwrap().unwrap().path();
    let meta = parquet::file::reader::SerializedFileReader::new(std::fs::File::open(&part).unwrap()).unwrap();
    use parquet::file::reader::FileReader;
    assert_eq!(meta.metadata().num_row_groups(), 1);
    // one 2500-step episode between two short ones: it starts a chunk of its own and is cut
    // every 1024 rows (1024 + 1024 + 452), the short ones keep theirs, so a chunk stays small
    let mut long = Episode::new(1, "s", 2, 1);
    for t in 0..2500 {
        long.push_step(&[t as f32, 1.0], &[0.5], 0.0, &[t as f32 + 1.0, 1.0], false, t == 2499, None);
    }
    let m2 = dir.path().join("long.mcap");
    let mut w = StoreWriter::create_kind(&m2, StoreKind::Mcap, StoreWriterOptions::new(2, 1)).unwrap();
    for e in [&eps[0], &long, &eps[2]] {
        w.write_episode(e).unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&m2).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let starts: Vec<u64> = summary.chunk_indexes.iter().map(|c| c.message_start_time).collect();
    // transition chunks start at rows 0 (the first short episode), 300, 1324, 2348, 2800 (the
    // last short one), then the episode-summary chunk
    assert_eq!(&starts[..5], &[0, 300, 1324, 2348, 2800], "{starts:?}");
    let r = StoreReader::open(&m2).unwrap();
    assert_eq!(r.read_episode(1).unwrap(), long);
    assert_eq!(r.read_episode(2).unwrap(), eps[2]);
    assert_eq!(r.read_steps_at(1, 1000, 50).unwrap().obs[0], 1000.0);
}

/// Steps `start..start + len` of `ep`, built from the whole episode.
fn steps_of(ep: &Episode, start: usize, len: usize) -> Episode {
    let (od, ad) = (ep.obs_dim, ep.action_dim);
    let mut s = Episode::new(ep.episode_id, ep.source.clone(), od, ad);
    for t in start..start + len {
        s.push_step(&ep.obs[t * od..(t + 1) * od], &ep.action[t * ad..(t + 1) * ad], ep.reward[t], &ep.next_obs[t * od..(t + 1) * od], ep.terminated[t], ep.truncated[t], ep.success.as_ref().map(|v| v[t]));
    }
    s.frames = ep.frames.as_ref().map(|f| f[start..start + len].to_vec());
    s
}

/// A segment's steps read alone (what a clip needs of a long episode) equal the same steps
/// of the whole episode, in both flavours, across row-group, chunk and part-file
/// boundaries (an MCAP episode longer than a chunk is cut across several), with the camera
/// frames; steps outside the episode are refused; whole episodes still read back equal.
#[test]
fn a_range_of_steps_reads_as_the_same_steps_of_the_whole_episode() {
    let dir = tempfile::tempdir().unwrap();
    let mut eps = episodes(40, 5, 2);
    for ep in &mut eps {
        ep.frames = Some((0..ep.len()).map(|t| [b"\x89PNG\r\n\x1a\n".as_slice(), &(ep.episode_id * 1000 + t as u64).to_le_bytes()].concat()).collect());
    }
    let frames = pbrl_store::Frames { encoding: "png".into(), source: "camera".into() };
    for (name, kind) in [("p", StoreKind::Parquet), ("m.mcap", StoreKind::Mcap)] {
        let path = dir.path().join(name);
        // chunks of 16 rows: most episodes are longer, so MCAP cuts them across chunks
        let opts = StoreWriterOptions::new(5, 2).with_group_target_rows(16).with_file_target_rows(400).with_frames(Some(frames.clone()));
        let mut w = StoreWriter::create_kind(&path, kind, opts).unwrap();
        for e in &eps {
            w.write_episode(e).unwrap();
        }
        w.finish().unwrap();
        let r = StoreReader::open(&path).unwrap();
        let streamed: Vec<Episode> = r.episodes().unwrap().map(|e| e.unwrap()).collect();
        assert_eq!(streamed, eps, "{name}: streamed episodes differ");
        for (pos, ep) in eps.iter().enumerate().step_by(3) {
            assert_eq!(&r.read_episode_at(pos).unwrap(), ep, "{name}: episode {pos}");
        }
        let mut checked = 0;
        for (pos, ep) in eps.iter().enumerate() {
            let n = ep.len();
            for (start, len) in [(0, n), (0, 1), (n - 1, 1), (n / 3, n - n / 3), (n / 4, (n / 2).max(1))] {
                assert_eq!(r.read_steps_at(pos, start, len).unwrap(), steps_of(ep, start, len), "{name}: episode {pos} steps {start}..{}", start + len);
                checked += 1;
            }
            assert!(matches!(r.read_steps_at(pos, n - 1, 2), Err(Error::InvalidEpisode { .. })), "{name}: past the end");
            assert!(r.read_steps_at(pos, 0, 0).is_err(), "{name}: no steps");
        }
        assert_eq!(checked, 5 * eps.len());
        assert!(matches!(r.read_steps_at(eps.len(), 0, 1), Err(Error::NoSuchEpisode { .. })));
    }
    // a foreign writer's MCAP store (the Python mcap writer, log times in nanoseconds, not
    // rows): the same steps as the whole episode's
    let foreign = StoreReader::open(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mcap/foreign_python.mcap")).unwrap();
    for pos in 0..foreign.index().len() {
        let ep = foreign.read_episode_at(pos).unwrap();
        let n = ep.len();
        for (start, len) in [(0, n), (n / 2, n - n / 2), (1.min(n - 1), 1)] {
            assert_eq!(foreign.read_steps_at(pos, start, len).unwrap(), steps_of(&ep, start, len), "foreign episode {pos} steps {start}..{}", start + len);
        }
    }
}
