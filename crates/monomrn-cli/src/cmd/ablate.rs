//! `monomrn ablate`: the paper's ablation study (Tables 3-5 and supplementary Table 6), every variant trained
//! from the same base config with the same budget and scored on one split, written as Markdown tables. Every
//! result records the split that scored it and the split its base config's choices were selected on.

use std::path::{Path, PathBuf};

use anyhow::Context;
use monomrn::ablation::{
    AblationOptions, StudySplit, TABLES, VARIANTS, Variant, VariantResult, finished_result,
    markdown_tables, run_variant, selection_flatters, skipped_scenes, variant_config,
};
use monomrn::config::MonoMrnConfig;
use monomrn::data::BadScene;
use monomrn::train::RunInfo;

use super::train::{Progress, git_revision};
use crate::guard::Guard;
use crate::output::{write_atomic, write_json};
use crate::report::report_skipped;

/// The study's tables, rewritten after every variant.
const ABLATION_MD: &str = "ablation.md";
/// The study's results as JSON, rewritten with the tables.
const ABLATION_JSON: &str = "ablation.json";

/// Flags of `monomrn ablate`.
#[derive(clap::Args)]
#[command(after_help = "Examples:
  monomrn ablate --list
  monomrn synth --kind nyu --scenes 240 --seed 1 --out data/synth-nyu
  monomrn ablate --config configs/synth-tiny.toml --data data/synth-nyu --out runs/ablation --epochs 2 \\
      --max-train-samples 160
  monomrn ablate --config configs/synth-tiny.toml --data data/synth-nyu --out runs/table3 --epochs 4 \\
      --max-train-samples 160 --seeds 42,43,44 --only coarse-only,full,paper-as-printed
  monomrn ablate --config configs/synth-tiny.toml --data data/synth-nyu --out runs/table3-test --epochs 4 \\
      --max-train-samples 160 --seeds 42,43,44 --only coarse-only,full,paper-as-printed --split test

Protocol: choose on the holdout split (the default: the training scenes after the first --max-train-samples,
which no variant trains on), then score the chosen model once with --split test. NYU and KITTI validate on
their test scenes, so --split val scores test scenes too. Every result records \"selected_on\" and
\"scored_on\"; a study whose two splits share scenes is marked as flattering its choices.

Each variant trains into OUT/<variant> (a normal run directory) and leaves OUT/<variant>/ablation-result.json.
OUT/ablation.md and OUT/ablation.json are rewritten after every variant, with every finished result in OUT
for the same base config and data (so two processes with different --only lists, one per core, fill one
set of tables). Rerunning the same command after a kill reuses finished variants and resumes the
interrupted one from its latest.ckpt.")]
pub struct Args {
    #[command(flatten)]
    pub device: super::DeviceArg,
    /// Base config: the full model (e.g. configs/synth-tiny.toml); each variant changes a few fields.
    #[arg(long, required_unless_present = "list")]
    pub config: Option<PathBuf>,
    /// Dataset root.
    #[arg(long, required_unless_present = "list")]
    pub data: Option<PathBuf>,
    /// Study directory.
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Run only these variants (comma-separated ids, see --list); default: all.
    #[arg(long, value_delimiter = ',', value_name = "IDS", value_parser = variant_ids())]
    pub only: Vec<String>,
    /// Override train.epochs of the base config (the same for every variant).
    #[arg(long, value_parser = super::parse::epochs)]
    pub epochs: Option<usize>,
    /// Train every variant once per seed (comma-separated), into OUT/seed-<S>/<variant>; the tables show
    /// mean ± std over the seeds. Default: the config's train.seed, into OUT/<variant>.
    #[arg(long, value_delimiter = ',', value_name = "SEEDS")]
    pub seeds: Vec<u64>,
    /// Override a field of the base config before the variants' own overrides (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = super::parse::config_override)]
    pub overrides: Vec<String>,
    /// Train on the first N training scenes only.
    #[arg(long, value_parser = super::parse::at_least_one)]
    pub max_train_samples: Option<usize>,
    /// Validate after each epoch on N validation scenes (0: none; variants are scored on their final weights).
    #[arg(long, default_value_t = 0)]
    pub max_val_samples: usize,
    /// Split the final weights are scored on: holdout (the training scenes after --max-train-samples, on
    /// which nothing trains), val or test.
    #[arg(long, value_enum, default_value_t = StudySplitArg::Holdout)]
    pub split: StudySplitArg,
    /// Split on which the base config's choices were selected (recorded with every result); required with
    /// --split val or test, holdout by default with --split holdout.
    #[arg(long, value_enum)]
    pub selected_on: Option<StudySplitArg>,
    /// Score on the first N scenes of the split only.
    #[arg(long, value_parser = super::parse::at_least_one)]
    pub max_eval_samples: Option<usize>,
    /// Also write the results as JSON to FILE (OUT/ablation.json is always written).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Print the variants and the tables they fill, and exit.
    #[arg(long)]
    pub list: bool,
    /// No progress bar and no per-variant lines.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub skip_bad: super::SkipBadArg,
    #[command(flatten)]
    pub recompute: super::RecomputeArg,
}

/// A split of the study ([`StudySplit`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StudySplitArg {
    /// The training scenes after the first --max-train-samples.
    Holdout,
    /// The validation split (NYU and KITTI: the test scenes).
    Val,
    /// The test split.
    Test,
}

impl From<StudySplitArg> for StudySplit {
    fn from(a: StudySplitArg) -> Self {
        match a {
            StudySplitArg::Holdout => Self::Holdout,
            StudySplitArg::Val => Self::Val,
            StudySplitArg::Test => Self::Test,
        }
    }
}

/// Runs `monomrn ablate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.list {
        print!("{}", variant_list());
        return Ok(());
    }
    let (Some(config_path), Some(data), Some(out)) = (&args.config, &args.data, &args.out) else {
        unreachable!("clap requires --config, --data and --out unless --list");
    };
    Guard::new()
        .reads("the config", config_path)
        .reads_dataset(data)
        .owns_folder("a file of the study", out)
        .writes_into("--out", out, [ABLATION_MD, ABLATION_JSON])
        .writes("--json", args.json.as_deref())
        .check()?;
    let mut base = MonoMrnConfig::load(config_path)?.with_overrides(&args.overrides)?;
    if let Some(e) = args.epochs {
        base.train.epochs = e;
    }
    base.validate()
        .with_context(|| format!("config {} after overrides", config_path.display()))?;
    let scored_on = StudySplit::from(args.split);
    let selected_on = match (args.selected_on, scored_on) {
        (Some(s), _) => StudySplit::from(s),
        (None, StudySplit::Holdout) => StudySplit::Holdout,
        (None, _) => anyhow::bail!(
            "--split {} needs --selected-on SPLIT: the split on which the base config's choices were selected",
            scored_on.name()
        ),
    };
    if scored_on == StudySplit::Holdout && args.max_train_samples.is_none() {
        anyhow::bail!(
            "--split holdout scores the training scenes after --max-train-samples N, which is missing \
             (or give --split test)"
        );
    }
    let chosen = chosen_variants(&args.only);
    // Every variant's config is checked before hours of training start.
    for v in &chosen {
        variant_config(&base, v)?;
    }
    let options = AblationOptions {
        data_root: data.clone(),
        out_dir: out.clone(),
        max_train_samples: args.max_train_samples,
        max_val_samples: Some(args.max_val_samples),
        scored_on,
        selected_on,
        max_eval_samples: args.max_eval_samples,
        device: args.device.device()?,
        recompute: args.recompute.on,
        run_info: RunInfo {
            git_revision: git_revision(),
        },
        bad_scenes: args.skip_bad.policy(),
    };
    // Every split the variants read is checked before the study folder exists.
    let skipped = skipped_scenes(&base, &options)?;
    report_skipped(&skipped);
    let created = !out.exists();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let outcome = run_study(&args, &base, &chosen, &options, &skipped);
    if outcome.is_err() && created {
        remove_empty_folders(out);
    }
    outcome
}

/// Removes `dir` and the folders in it when they hold no file: what a study that failed before any variant
/// finished leaves (the variants' own runs remove their files).
fn remove_empty_folders(dir: &Path) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                remove_empty_folders(&e.path());
            }
        }
    }
    let _ = std::fs::remove_dir(dir);
}

/// The sentence of the tables' header that names the scenes `--skip-bad` left out (none: empty).
fn left_out(skipped: &[BadScene]) -> String {
    if skipped.is_empty() {
        return String::new();
    }
    let names: Vec<&str> = skipped.iter().map(|s| s.scene.as_str()).collect();
    format!(
        "Left out, their files missing or unreadable (--skip-bad): {}.\n\n",
        names.join(", ")
    )
}

/// Trains and scores the `chosen` variants of `base` into the study folder, rewriting the tables after each;
/// the variants are chosen on the split `options.selected_on` and scored on `options.scored_on`; `skipped`
/// are the scenes the datasets leave out.
fn run_study(
    args: &Args,
    base: &MonoMrnConfig,
    chosen: &[&'static Variant],
    options: &AblationOptions,
    skipped: &[BadScene],
) -> anyhow::Result<()> {
    let (selected_on, scored_on) = (options.selected_on, options.scored_on);
    let (Some(config_path), Some(data), Some(out)) = (&args.config, &args.data, &args.out) else {
        unreachable!("clap requires --config, --data and --out unless --list");
    };

    // One study per seed: the base config with that seed, in its own directory.
    let studies: Vec<(MonoMrnConfig, PathBuf)> = if args.seeds.is_empty() {
        vec![(base.clone(), out.clone())]
    } else {
        args.seeds
            .iter()
            .map(|&seed| {
                let mut c = base.clone();
                c.train.seed = seed;
                (c, out.join(format!("seed-{seed}")))
            })
            .collect()
    };
    let seeds: Vec<String> = studies
        .iter()
        .map(|(c, _)| c.train.seed.to_string())
        .collect();
    let flatters = if (selected_on, scored_on) == (StudySplit::Holdout, StudySplit::Holdout) {
        " These scores are for choosing: score the chosen model once with --split test --selected-on \
         holdout."
            .to_string()
    } else if selection_flatters(selected_on, scored_on) {
        format!(
            " The choices were selected on the {} split, which shares scenes with the {} split: these scores \
             flatter them.",
            selected_on.name(),
            scored_on.name()
        )
    } else {
        String::new()
    };
    let header = format!(
        "Ablation study: base config {}, data {}, {} epochs, seed{} {}{}, selected on the {} split, scored on \
         the {} split{}.{flatters}\n\n",
        config_path.display(),
        data.display(),
        base.train.epochs,
        if seeds.len() > 1 { "s" } else { "" },
        seeds.join(", "),
        args.max_train_samples.map_or(String::new(), |n| format!(
            " on the first {n} training scenes"
        )),
        selected_on.name(),
        scored_on.name(),
        args.max_eval_samples
            .map_or(String::new(), |n| format!(" (first {n} scenes)")),
    ) + &left_out(skipped);
    // Every finished result in OUT joins the tables, those of another process's `--only` too, read afresh at
    // each write so that the last process to finish writes the whole study.
    let study_options = |dir: &PathBuf| AblationOptions {
        out_dir: dir.clone(),
        ..options.clone()
    };
    let tables = || -> anyhow::Result<(String, Vec<VariantResult>)> {
        let mut done = Vec::new();
        for v in VARIANTS {
            for (config, dir) in &studies {
                done.extend(finished_result(config, v, &study_options(dir))?);
            }
        }
        Ok((format!("{header}{}", markdown_tables(&done)), done))
    };
    let runs: Vec<(&Variant, &(MonoMrnConfig, PathBuf))> = chosen
        .iter()
        .flat_map(|v| studies.iter().map(move |s| (*v, s)))
        .collect();
    for (i, (v, (config, dir))) in runs.iter().enumerate() {
        if !args.quiet {
            eprintln!(
                "[{}/{}] {} (seed {}): {}",
                i + 1,
                runs.len(),
                v.id,
                config.train.seed,
                v.summary
            );
        }
        let mut progress = Progress::new(args.quiet);
        progress.report_skipped = false;
        let (result, reused) = run_variant(config, v, &study_options(dir), &mut progress)?;
        progress.bar.finish_and_clear();
        if !args.quiet {
            eprintln!(
                "    {}: SC IoU {:.2} %, mIoU {:.2} % (coarse {:.2} %), {} steps in {:.1} min",
                if reused { "reused" } else { "done" },
                100.0 * result.r#final.sc_iou,
                100.0 * result.r#final.ssc_miou,
                100.0 * result.coarse.ssc_miou,
                result.steps,
                result.train_seconds / 60.0
            );
        }
        let (md, done) = tables()?;
        write_atomic(&out.join(ABLATION_MD), md.as_bytes())?;
        write_json(&out.join(ABLATION_JSON), &done)?;
    }
    let (md, done) = tables()?;
    if let Some(path) = &args.json {
        write_json(path, &done)?;
    }
    use std::io::Write;
    std::io::stdout().write_all(md.as_bytes())?;
    Ok(())
}

/// The ids `--only` accepts, so that clap refuses an unknown one (exit 2) and lists the others.
fn variant_ids() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(VARIANTS.iter().map(|v| v.id))
}

/// The variants `--only` names, in the study's order (all when it names none).
fn chosen_variants(only: &[String]) -> Vec<&'static Variant> {
    VARIANTS
        .iter()
        .filter(|v| only.is_empty() || only.iter().any(|id| id == v.id))
        .collect()
}

/// `--list`: each variant with its overrides, then each table with the variants of its rows.
fn variant_list() -> String {
    let mut out = String::from("Variants (id: overrides on the base config):\n");
    let id_width = VARIANTS.iter().map(|v| v.id.len()).max().unwrap_or(0) + 2;
    for v in VARIANTS {
        let overrides = if v.overrides.is_empty() {
            "(none)".to_string()
        } else {
            v.overrides.join(" ")
        };
        out.push_str(&format!(
            "  {:<id_width$}{overrides:<56}# {}\n",
            v.id, v.summary
        ));
    }
    let label_width = TABLES
        .iter()
        .flat_map(|t| t.rows.iter().map(|(label, _)| label.len()))
        .max()
        .unwrap_or(0)
        + 2;
    for t in TABLES {
        out.push_str(&format!("{}:\n", t.title));
        for &(label, id) in t.rows.iter().filter(|(l, _)| !l.is_empty()) {
            out.push_str(&format!("  {label:<label_width$}{id}\n"));
        }
    }
    out
}
