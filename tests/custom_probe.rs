//! The example probe (`examples/custom_probe.rs`), a bevy system, runs next
//! to the built-in ones in two instances, each writing its own table: the
//! same grains, times and spins as the built-in probe at the same height and
//! band (a different code path over the same grains).

#[path = "../examples/custom_probe.rs"]
mod example;

use std::collections::BTreeSet;

use arrow::array::{AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, UInt64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

fn read(dir: &std::path::Path) -> Vec<RecordBatch> {
    let mut parts: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    parts.sort();
    parts
        .iter()
        .filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with("part-"))
        .flat_map(|p| {
            ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(p).unwrap()).unwrap().build().unwrap()
        })
        .map(|b| b.unwrap())
        .collect()
}

/// (time in microseconds, grain id, spin bits) of every row.
fn rows(batches: &[RecordBatch], keep: impl Fn(&RecordBatch, usize) -> bool) -> BTreeSet<(u64, u64, u64)> {
    let mut out = BTreeSet::new();
    for b in batches {
        let t = b.column_by_name("time_s").unwrap().as_primitive::<Float64Type>();
        let id = b.column_by_name("grain_id").unwrap().as_primitive::<UInt64Type>();
        let w = b.column_by_name("spin_rad_s").unwrap().as_primitive::<Float64Type>();
        for i in 0..b.num_rows() {
            if keep(b, i) {
                out.insert(((t.value(i) * 1e6).round() as u64, id.value(i), w.value(i).to_bits()));
            }
        }
    }
    out
}

#[test]
fn the_example_probe_writes_its_own_table_matching_the_built_in_probe() {
    let out = std::env::temp_dir().join(format!("saltecs-custom-probe-{}", std::process::id()));
    let sets: Vec<String> = [
        "grains.bed_count=600",
        "grains.bed_csv=none",
        "domain.width_m=0.02",
        "physics.gas=Column",
        "time.duration_s=0.06",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let scene = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/quick.ron");
    let summary = example::run(scene.to_str().unwrap(), &sets, &[("spin", 0.004), ("spin_20mm", 0.020)], &out).unwrap();
    let probes = read(&out.join("probes"));
    for (table, z_probe) in [("spin", 0.004), ("spin_20mm", 0.020)] {
        assert!(summary.tables.contains_key(table), "{:?}", summary.tables.keys());
        let custom = rows(&read(&out.join(table)), |_, _| true);
        assert!(!custom.is_empty(), "grains pass {z_probe} m above the bed within 60 ms of wind");
        let builtin = rows(&probes, |b, i| {
            let z = b.column_by_name("z_probe_m").unwrap().as_primitive::<Float64Type>();
            z.value(i) == z_probe
        });
        assert_eq!(custom, builtin, "same samples as the built-in probe at {z_probe} m");
        assert_eq!(summary.tables[table].rows as usize, custom.len());
    }
    std::fs::remove_dir_all(&out).unwrap();
}
