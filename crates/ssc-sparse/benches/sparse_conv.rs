//! Criterion benchmarks of the sparse-convolution kernels on the `monomrn bench sparse` scenes.
//! Ids carry the parameters: `sparse_conv3d/<subm|regular>/k3/c<C>/<case>/<rulebook|forward|backward>`.
//! Inputs are built from a fixed seed outside the timed loop.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_main};
use ssc_sparse::bench::Case;
use ssc_sparse::kernels::{conv_backward_input, conv_backward_weight, conv_forward};
use ssc_sparse::{Rulebook, RulebookKind};

const SEED: u64 = 0;
const KERNEL: usize = 3;

fn values(n: usize, salt: u32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(salt) % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("sparse_conv3d");
    group.sample_size(10);
    for case in [Case::IndoorRandom20k, Case::OutdoorSurface100k] {
        let set = Arc::new(case.build(SEED).expect("bench scene"));
        for channels in [32usize, 64] {
            for kind in [RulebookKind::Submanifold, RulebookKind::Regular] {
                let tag = match kind {
                    RulebookKind::Submanifold => "subm",
                    RulebookKind::Regular => "regular",
                };
                let id = format!("{tag}/k{KERNEL}/c{channels}/{}", case.name());
                let rb = Rulebook::build(&set, kind, KERNEL).expect("rulebook");
                let x = values(set.len() * channels, 1);
                let w = values(KERNEL.pow(3) * channels * channels, 2);
                let g = values(rb.output_len() * channels, 3);
                if channels == 32 {
                    group.bench_function(format!("{id}/rulebook"), |b| {
                        b.iter(|| black_box(Rulebook::build(&set, kind, KERNEL).expect("rulebook")))
                    });
                }
                group.bench_function(format!("{id}/forward"), |b| {
                    b.iter(|| black_box(conv_forward(&rb, &x, channels, &w, None, channels)))
                });
                group.bench_function(format!("{id}/backward"), |b| {
                    b.iter(|| {
                        black_box(conv_backward_input(&rb, &g, &w, channels, channels));
                        black_box(conv_backward_weight(&rb, &x, &g, channels, channels))
                    })
                });
            }
        }
    }
    group.finish();
}

// `criterion_group!` defines a public function that cannot carry a doc comment.
#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(benches, super::bench);
}
use group::benches;
criterion_main!(benches);
