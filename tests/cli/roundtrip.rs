//! Parquet → MCAP → Parquet and MCAP → Parquet → MCAP are bit-identical; other engines read
//! what we write.
use crate::util::*;

#[test]
fn parquet_mcap_parquet_is_bit_identical() {
    let dir = tmp();
    let (a, m, b) = (dir.path().join("a"), dir.path().join("m.mcap"), dir.path().join("b"));
    // Small row groups and several seed files so the store spans many groups.
    ok(&[&"convert", &fixture("lire/np2_p4_ends_seed0.pkl"), &fixture("lire/np2_p3_ends_seed1.pkl"), &"-o", &a, &"--group-rows", &"150"]);
    ok(&[&"convert", &a, &"-o", &m, &"--group-rows", &"150"]);
    ok(&[&"convert", &m, &"-o", &b, &"--group-rows", &"150"]);
    let (ta, tb) = (tree_bytes(&a), tree_bytes(&b));
    assert_eq!(ta.iter().map(|x| &x.0).collect::<Vec<_>>(), tb.iter().map(|x| &x.0).collect::<Vec<_>>());
    for ((name, x), (_, y)) in ta.iter().zip(tb.iter()) {
        assert!(x == y, "{name} differs after Parquet -> MCAP -> Parquet");
    }
    let m2 = dir.path().join("m2.mcap");
    ok(&[&"convert", &b, &"-o", &m2, &"--group-rows", &"150"]);
    assert!(std::fs::read(&m).unwrap() == std::fs::read(&m2).unwrap(), "MCAP -> Parquet -> MCAP differs");
    // Independent readers agree with the index, and the values still equal the pickles.
    check_store(&[&"engines", &"--store", &a]);
    check_store(&[&"engines", &"--store", &m]);
    check_store(&[&"compare", &"--store", &m, &"--format", &"lire-pickle", &fixture("lire/np2_p4_ends_seed0.pkl"), &fixture("lire/np2_p3_ends_seed1.pkl")]);
}

#[test]
fn row_groups_hold_whole_episodes() {
    let dir = tmp();
    let a = dir.path().join("a");
    ok(&[&"convert", &fixture("lire/np2_p5_terminations.pkl"), &"-o", &a, &"--group-rows", &"50"]);
    // pyarrow: every row group's episode ids are whole episodes of the index.
    let out = py(
        "import pyarrow.parquet as pq,sys,glob,collections\nroot=sys.argv[1]\nidx=pq.read_table(root+'/episodes.parquet').to_pylist()\nlen_of={e['episode_id']:e['length'] for e in idx}\ngroups=0\nfor f in sorted(glob.glob(root+'/transitions/*.parquet')):\n  pf=pq.ParquetFile(f)\n  for g in range(pf.num_row_groups):\n    groups+=1\n    c=collections.Counter(pf.read_row_group(g,columns=['episode_id']).column(0).to_pylist())\n    assert all(len_of[k]==v for k,v in c.items()),(f,g,c)\nfor e in idx:\n  pf=pq.ParquetFile(root+'/'+e['file'])\n  t=pf.read_row_group(e['row_group'],columns=['episode_id','step'])\n  ids=t.column(0).to_pylist()\n  assert ids.index(e['episode_id'])+sum(pf.metadata.row_group(i).num_rows for i in range(e['row_group']))==e['file_row']\nprint(groups)",
        &[&a],
    );
    // lengths 40, 25, 60, 33, 60 with groups closed at >= 50 rows: [40+25], [60], [33+60]
    assert_eq!(out.trim(), "3", "row groups");
}

#[test]
fn mcap_chunks_hold_whole_episodes_and_episode_index_trails() {
    let dir = tmp();
    let m = dir.path().join("m.mcap");
    ok(&[&"convert", &fixture("lire/np2_p5_terminations.pkl"), &"-o", &m, &"--group-rows", &"50"]);
    let out = py(
        "import sys\nfrom mcap.reader import make_reader\nr=make_reader(open(sys.argv[1],'rb'))\ns=r.get_summary()\ntopics={c.id:c.topic for c in s.channels.values()}\nassert s.chunk_indexes, 'no chunks'\nfor ci in s.chunk_indexes: assert ci.compression=='zstd', ci.compression\nonly_ep=[ci for ci in s.chunk_indexes if set(topics[k] for k in ci.message_index_offsets)=={'/pbrl/episode'}]\nassert len(only_ep)>=1, 'episode messages not in their own chunk'\nassert s.chunk_indexes[-1] in only_ep\nmeta=[m.name for m in r.iter_metadata()]\nassert meta==['pbrl.dataset'], meta\nprint(len(s.chunk_indexes))",
        &[&m],
    );
    assert!(out.trim().parse::<u32>().unwrap() >= 4, "{out}");
}
