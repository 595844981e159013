//! MonoMRN end to end (Sec. 3, Fig. 2): the coarse MSSC stage ([`CoarseStage`]: encoder, depth, surface
//! projection, 3D network, head) then the Masked Recurrent Network ([`Mrn`]: projection for x, MS-GRU
//! iterations, head, mask updating).

use burn::prelude::*;

use super::coarse_stage::CoarseStage;
use super::io::{LogitGrid, MonoMrnOutput, SceneBatch};
use super::mrn::{Mrn, MrnOutput, MrnSettings};
use super::resample::upsample_trilinear;
use super::weights::{LoadReport, WeightsError, load_torchvision_resnet};
use crate::config::{DepthSource, GruKind, ModelSettings, MonoMrnConfig};

/// Errors of checking a batch against the model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BatchError {
    /// The depth source needs a depth map and the batch has none.
    #[error("depth.source = {configured:?} needs a depth map in the batch")]
    MissingDepth {
        /// The configured source.
        configured: DepthSource,
    },
    /// Sizes disagree.
    #[error("{what}: expected {expected:?}, got {actual:?}")]
    Shape {
        /// What was checked.
        what: &'static str,
        /// Expected dims.
        expected: Vec<usize>,
        /// Actual dims.
        actual: Vec<usize>,
    },
}

/// The MonoMRN network.
#[derive(Module, Debug)]
pub struct MonoMrn {
    /// The coarse MSSC stage (Sec. 3.2): image to `h0`, `y0`.
    pub coarse: CoarseStage,
    /// The Masked Recurrent Network (Sec. 3.3; absent with 0 iterations: the coarse baseline).
    pub mrn: Option<Mrn>,
    /// The config sections the model was built from (not `[train]`; not parameters).
    #[module(skip)]
    pub settings: ModelSettings,
}

/// What [`MonoMrn::forward`] is asked for beyond the batch. The default is what the metrics score: the logits
/// on the evaluation grid, the predicted initial mask.
#[derive(Debug, Clone, Default)]
pub struct ForwardOptions {
    /// The grid of the returned logits: the evaluation grid, or the model grid, from which the losses
    /// ([`crate::loss::ClassSums::of_upsampled`]) and the arg-max ([`crate::train::argmax_labels`]) upsample
    /// them themselves, without an evaluation-grid tensor.
    pub grid: LogitGrid,
    /// A given initial mask `m0` (`[B, 1, X, Y, Z]` at the model grid) instead of the predicted one: an
    /// oracle-mask experiment, and the benchmarks' way to run the MS-GRU on a realistic mask with random
    /// weights (whose m0 would cover nearly everything). The coarse baseline has no MRN and ignores it.
    pub initial_mask: Option<Tensor<5, Bool>>,
}

impl ForwardOptions {
    /// The logits on the model grid (training's losses, the arg-max, the benchmarks).
    pub fn model_grid() -> Self {
        Self {
            grid: LogitGrid::Model,
            initial_mask: None,
        }
    }

    /// These options with `m0` given.
    pub fn with_initial_mask(self, mask: Option<Tensor<5, Bool>>) -> Self {
        Self {
            initial_mask: mask,
            ..self
        }
    }
}

impl MonoMrn {
    /// Builds a randomly initialised model. Call `config.validate()` first ([`MonoMrnConfig::load`] does).
    pub fn init(config: &MonoMrnConfig, device: &Device) -> Self {
        Self {
            coarse: CoarseStage::init(config, device),
            mrn: MrnSettings::from_config(config).map(|m| m.init(device)),
            settings: ModelSettings::from(config),
        }
    }

    /// The depth stage's prediction for a batch of images (`None` without a stage): what `train-depth` trains
    /// and scores, without running the scene network.
    ///
    /// # Shapes
    /// `batch.image`: `[b, 3, H, W]` -> `[b, H, W]` metres, through each sample's camera.
    pub fn predict_depth(&self, batch: &SceneBatch) -> Option<Tensor<3>> {
        self.coarse
            .depth_stage
            .as_ref()
            .map(|s| s.forward(batch.image.clone(), &batch.geometry))
    }

    /// Freezes the depth stage (no gradients, batch-norm statistics kept): how a scene model trains on it.
    pub fn freeze_depth_stage(mut self) -> Self {
        self.coarse.depth_stage = self.coarse.depth_stage.map(Module::freeze);
        self
    }

    /// Switches the GRU between dense and masked-sparse on the same weights (the benchmarks compare the two).
    pub fn set_gru(&mut self, gru: GruKind) {
        self.settings.mrn.gru = gru;
        if let Some(mrn) = &mut self.mrn {
            mrn.settings.mrn.gru = gru;
        }
    }

    /// Loads `encoder.pretrained` (torchvision ImageNet weights) into the backbone when the config names a file;
    /// `Ok(None)` when it does not.
    ///
    /// # Errors
    /// [`WeightsError`] naming the file (unreadable, unknown format, keys or shapes that do not match).
    pub fn load_pretrained_encoder(&mut self) -> Result<Option<LoadReport>, WeightsError> {
        let Some(path) = self.settings.encoder.pretrained.clone() else {
            return Ok(None);
        };
        load_torchvision_resnet(&mut self.coarse.encoder.backbone, &path).map(Some)
    }

    /// The config sections the model was built from.
    pub fn config(&self) -> &ModelSettings {
        &self.settings
    }

    /// Checks a batch before [`Self::forward`] (which panics on what this reports).
    ///
    /// # Errors
    /// [`BatchError`].
    pub fn check_batch(&self, batch: &SceneBatch) -> Result<(), BatchError> {
        let c = self.config();
        let [b, ch, h, w] = batch.image.dims();
        let [iw, ih] = c.dataset.image_size;
        if ch != 3 || h != ih || w != iw {
            return Err(BatchError::Shape {
                what: "image [B, 3, H, W]",
                expected: vec![b, 3, ih, iw],
                actual: vec![b, ch, h, w],
            });
        }
        if batch.geometry.len() != b {
            return Err(BatchError::Shape {
                what: "geometry per sample",
                expected: vec![b],
                actual: vec![batch.geometry.len()],
            });
        }
        for g in &batch.geometry {
            if g.grid.dims != c.grid.dims || g.image_size != [iw, ih] {
                return Err(BatchError::Shape {
                    what: "geometry grid dims and image size",
                    expected: [c.grid.dims.as_slice(), &[iw, ih]].concat(),
                    actual: [g.grid.dims.as_slice(), &g.image_size].concat(),
                });
            }
        }
        match &batch.depth_m {
            Some(d) if d.dims() != [b, ih, iw] => Err(BatchError::Shape {
                what: "depth_m [B, H, W]",
                expected: vec![b, ih, iw],
                actual: d.dims().to_vec(),
            }),
            None if c.depth.source.needs_file() => Err(BatchError::MissingDepth {
                configured: c.depth.source,
            }),
            _ => Ok(()),
        }
    }

    /// The full forward pass: the coarse stage, then the MRN on what it computed (Fig. 2).
    ///
    /// # Shapes
    /// See [`SceneBatch`] and [`MonoMrnOutput`].
    ///
    /// # Panics
    /// If [`Self::check_batch`] would fail, or `options.initial_mask` has the wrong shape.
    pub fn forward(&self, batch: &SceneBatch, options: ForwardOptions) -> MonoMrnOutput {
        if let Err(e) = self.check_batch(batch) {
            panic!("invalid batch: {e}");
        }
        let coarse = self.coarse.forward(batch);
        let (y0, depth_m, depth_source) = (
            coarse.y0.clone(),
            coarse.depth_m.clone(),
            coarse.depth_source,
        );
        let refined = match &self.mrn {
            Some(mrn) => mrn.forward(
                coarse,
                &batch.geometry,
                &self.coarse.head,
                options.initial_mask,
            ),
            None => MrnOutput::coarse_only(&y0, self.settings.mask.threshold),
        };
        let f = self.settings.grid.eval_upsample;
        let at_grid = |l| match options.grid {
            LogitGrid::Evaluation if f > 1 => upsample_trilinear(l, f),
            _ => l,
        };
        MonoMrnOutput {
            logits: std::iter::once(y0)
                .chain(refined.logits)
                .map(at_grid)
                .collect(),
            mask_logits: refined.mask_logits,
            masks: refined.masks,
            depth_m,
            depth_source,
            gru_steps: refined.gru_steps,
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::Distribution;

    use super::*;
    use crate::config::{ConvKind, GruKind, ProjectionKind, WeightSharing};
    use crate::model::geometry::standard_geometry;
    use crate::model::mrn::ReadoutHead;

    fn tiny() -> MonoMrnConfig {
        MonoMrnConfig::synth_tiny()
    }

    /// A batch of `b` random images with a wall 3 m away (plus noise) as depth.
    fn batch(config: &MonoMrnConfig, b: usize, device: &Device) -> SceneBatch {
        let [w, h] = config.dataset.image_size;
        let g = standard_geometry(config).unwrap();
        let depth = Tensor::<3>::random([b, h, w], Distribution::Uniform(2.5, 3.5), device);
        SceneBatch {
            image: Tensor::<4>::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), device),
            depth_m: Some(depth),
            geometry: vec![g; b],
        }
    }

    /// y0..y2 at the 60x36x60 evaluation grid, m0..m2 and two updater outputs at the 30x18x30 model grid.
    #[test]
    fn synth_tiny_forward_shapes() {
        let device = Device::flex();
        let c = tiny();
        let model = MonoMrn::init(&c, &device);
        let out = model.forward(&batch(&c, 2, &device), ForwardOptions::default());
        let stats = &out.gru_steps;
        assert_eq!(out.logits.len(), 3);
        assert!(out.logits.iter().all(|l| l.dims() == [2, 12, 60, 36, 60]));
        assert_eq!(out.masks.len(), 3);
        assert!(out.masks.iter().all(|m| m.dims() == [2, 1, 30, 18, 30]));
        assert_eq!(out.mask_logits.len(), 2);
        assert_eq!(
            out.occupancy_probability(0).unwrap().dims(),
            [2, 1, 30, 18, 30]
        );
        assert_eq!(stats.len(), 2);
        assert!(stats.iter().all(|s| s.macs < s.dense_macs && s.active > 0));
    }

    fn assert_every_parameter_gets_a_gradient(model: &MonoMrn, loss: Tensor<1>) {
        let grads = loss.backward();
        let (mut checked, mut missing) = (0, Vec::new());
        crate::model::cost::for_each_trainable(model, |path, t| {
            checked += 1;
            if !t.grad_abs_sum(&grads).is_some_and(|s| s > 0.0) {
                missing.push(path.to_string());
            }
        });
        assert!(checked > 50, "visited {checked} parameters");
        assert!(missing.is_empty(), "no gradient for {missing:?}");
    }

    /// A loss on the MRN's outputs y_1..y_N only (the mean square of each).
    fn mrn_outputs_loss(out: &MonoMrnOutput) -> Tensor<1> {
        out.logits[1..]
            .iter()
            .map(|l| l.clone().powf_scalar(2.0).mean())
            .reduce(|a, b| a + b)
            .expect("the model has an MRN")
    }

    fn all_outputs_loss(out: &MonoMrnOutput) -> Tensor<1> {
        let mut loss = out
            .logits
            .iter()
            .map(|l| l.clone().powf_scalar(2.0).mean())
            .reduce(|a, b| a + b)
            .unwrap();
        for m in &out.mask_logits {
            loss = loss + m.clone().powf_scalar(2.0).mean();
        }
        loss
    }

    /// Forward + backward of `synth-tiny.toml`: every trainable tensor of the model receives a non-zero gradient.
    ///
    /// The coarse channel attention squeezes 16 channels to 4 through a ReLU; with all 4 dead for the one sample
    /// (about 1 init in 16) its weights rightly get no gradient. Burn's device RNG is shared by the tests running
    /// in parallel in this process, so the seed does not fix the init; a squeeze bias of 10 keeps those units
    /// alive whatever the init, and the test checks the wiring, not the luck of the draw.
    #[test]
    fn synth_tiny_backward_reaches_every_parameter() {
        let device = Device::flex().autodiff();
        device.seed(42);
        let c = tiny();
        let mut model = MonoMrn::init(&c, &device);
        keep_attention_alive(&mut model, &device);
        wake_correction_head(&mut model, &device);
        let out = model.forward(&batch(&c, 1, &device), ForwardOptions::default());
        assert_every_parameter_gets_a_gradient(&model, all_outputs_loss(&out));
    }

    /// A squeeze bias of 10 keeps the 4 ReLU units of the coarse channel attention alive whatever the init
    /// (see [`synth_tiny_backward_reaches_every_parameter`]).
    fn keep_attention_alive(model: &mut MonoMrn, device: &Device) {
        let squeeze = &mut model.coarse.net.attention.squeeze;
        let hidden = squeeze.weight.dims()[1];
        squeeze.bias = Some(burn::module::Param::from_tensor(
            Tensor::<1>::ones([hidden], device).mul_scalar(10.0),
        ));
    }

    /// The correction head (`mrn.head = "corrected"`) starts with a zero classifier, so the layer behind it
    /// gets its first gradient only after one step; a classifier of 0.01 lets one backward reach it.
    fn wake_correction_head(model: &mut MonoMrn, device: &Device) {
        if let Some(ReadoutHead::Corrected(correction)) =
            model.mrn.as_mut().and_then(|m| m.head.as_mut())
        {
            let fc2 = &mut correction.fc2;
            fc2.weight = burn::module::Param::from_tensor(
                Tensor::<5>::ones(fc2.weight.dims(), device).mul_scalar(0.01),
            );
        }
    }

    /// The depth head variant runs without a given depth map and its loss trains the head.
    #[test]
    fn depth_head_variant_trains_the_head() {
        let device = Device::flex().autodiff();
        let mut c = tiny();
        c.depth.source = DepthSource::Head;
        let mut model = MonoMrn::init(&c, &device);
        keep_attention_alive(&mut model, &device);
        wake_correction_head(&mut model, &device);
        let mut b = batch(&c, 1, &device);
        let gt = b.depth_m.take().unwrap();
        let out = model.forward(&b, ForwardOptions::default());
        assert_eq!(out.depth_source, DepthSource::Head);
        let loss = all_outputs_loss(&out) + crate::loss::depth_loss(out.depth_m.clone(), gt);
        assert_every_parameter_gets_a_gradient(&model, loss);
    }

    /// With `mask.detach_input` the mask updater's loss reaches the updater but not the MSSC head it reads
    /// from; without it, it reaches both.
    #[test]
    fn detached_updater_input_keeps_the_mask_loss_off_the_head() {
        use crate::model::cost::TensorInfo;
        let device = Device::flex().autodiff();
        for detach in [true, false] {
            let mut c = tiny();
            // A head that the MRN's losses reach, so that only the detach decides.
            c.mrn.head = crate::config::MrnHead::Shared;
            c.mrn.coarse_gradient = crate::config::CoarseGradient::Flows;
            c.mask.detach_input = Some(detach);
            c.mask.init = true;
            let model = MonoMrn::init(&c, &device);
            let out = model.forward(&batch(&c, 1, &device), ForwardOptions::default());
            let mask_loss = out
                .mask_logits
                .iter()
                .map(|m| m.clone().powf_scalar(2.0).mean())
                .reduce(|a, b| a + b)
                .unwrap();
            let grads = mask_loss.backward();
            let head = model
                .coarse
                .head
                .fc2
                .weight
                .val()
                .grad_abs_sum(&grads)
                .unwrap_or(0.0);
            let updater = model
                .mrn
                .as_ref()
                .and_then(|m| m.mask_updater.as_ref())
                .expect("the full model has an updater")
                .conv2
                .weight
                .val()
                .grad_abs_sum(&grads)
                .unwrap_or(0.0);
            assert!(updater > 0.0, "detach = {detach}: the updater learns");
            assert_eq!(
                head > 0.0,
                !detach,
                "detach = {detach}: head gradient {head}"
            );
        }
    }

    /// What the losses of `y_1..y_N` train under each `mrn.coarse_gradient`: with `stopped` the MRN and the
    /// shared head, not the coarse 3D network; with `mrn-only` the MRN alone; with `flows` all three.
    #[test]
    fn coarse_gradient_decides_what_the_mrn_losses_train() {
        use crate::config::CoarseGradient;
        use crate::model::cost::TensorInfo;
        let device = Device::flex().autodiff();
        for (mode, head_learns, coarse_learns) in [
            (CoarseGradient::Flows, true, true),
            (CoarseGradient::Stopped, true, false),
            (CoarseGradient::MrnOnly, false, false),
        ] {
            let mut c = tiny();
            c.mrn.coarse_gradient = mode;
            let mut model = MonoMrn::init(&c, &device);
            keep_attention_alive(&mut model, &device);
            let out = model.forward(&batch(&c, 1, &device), ForwardOptions::default());
            let grads = mrn_outputs_loss(&out).backward();
            let learns = |t: &dyn TensorInfo| t.grad_abs_sum(&grads).is_some_and(|g| g > 0.0);
            let gru = &model.mrn.as_ref().expect("the full model has an MRN").grus[0];
            assert!(
                learns(&gru.candidate.weight.val()),
                "{mode:?}: the GRU learns"
            );
            let head = model.coarse.head.fc2.weight.val();
            assert_eq!(learns(&head), head_learns, "{mode:?}: shared head");
            let coarse = model.coarse.net.attention.squeeze.weight.val();
            assert_eq!(
                learns(&coarse),
                coarse_learns,
                "{mode:?}: coarse 3D network"
            );
        }
    }

    /// `mrn.head = "corrected"` starts as the shared head: at initialisation its `y_t` are those of the same
    /// weights with `"shared"`; under `mrn-only` the MRN's losses train the correction and not the shared head.
    #[test]
    fn corrected_head_starts_as_the_shared_head_and_learns_alone() {
        use crate::config::{CoarseGradient, MrnHead};
        use crate::model::cost::TensorInfo;
        let device = Device::flex().autodiff();
        let mut c = tiny();
        c.mrn.head = MrnHead::Corrected;
        c.mrn.coarse_gradient = CoarseGradient::MrnOnly;
        c.mask.dropout = 0.0; // the two forwards below must draw the same masks
        let mut model = MonoMrn::init(&c, &device);
        keep_attention_alive(&mut model, &device);
        let input = batch(&c, 1, &device);
        let out = model.forward(&input, ForwardOptions::default());

        let mut shared = model.clone();
        let mrn = shared.mrn.as_mut().expect("the full model has an MRN");
        mrn.head = None;
        mrn.settings.mrn.head = MrnHead::Shared;
        let reference = shared.forward(&input, ForwardOptions::default());
        for (t, (a, b)) in out.logits.iter().zip(&reference.logits).enumerate() {
            let diff: f32 = (a.clone() - b.clone()).abs().max().into_scalar();
            assert_eq!(diff, 0.0, "y_{t}: the correction starts at zero");
        }

        let grads = mrn_outputs_loss(&out).backward();
        let learns = |t: &dyn TensorInfo| t.grad_abs_sum(&grads).is_some_and(|g| g > 0.0);
        let Some(ReadoutHead::Corrected(correction)) =
            model.mrn.as_ref().and_then(|m| m.head.as_ref())
        else {
            panic!("a corrected head has a correction");
        };
        assert!(
            learns(&correction.fc2.weight.val()),
            "the correction learns"
        );
        assert!(
            !learns(&model.coarse.head.fc2.weight.val()),
            "the shared head does not"
        );
    }

    /// Every ablation switch builds and runs with the expected number of outputs.
    #[test]
    fn every_ablation_runs() {
        let device = Device::flex();
        let base = tiny();
        type Edit = Box<dyn Fn(&mut MonoMrnConfig)>;
        let variants: Vec<(&str, Edit, usize, usize)> = vec![
            (
                "surface",
                Box::new(|c| c.projection.mrn = ProjectionKind::Surface),
                3,
                2,
            ),
            (
                "sight",
                Box::new(|c| c.projection.mrn = ProjectionKind::Sight),
                3,
                2,
            ),
            ("dense", Box::new(|c| c.mrn.gru = GruKind::Dense), 3, 2),
            (
                "subm",
                Box::new(|c| c.mrn.conv = Some(ConvKind::SubmanifoldOnly)),
                3,
                2,
            ),
            (
                "untied3",
                Box::new(|c| {
                    c.mrn.weights = WeightSharing::Untied;
                    c.mrn.iterations = 3
                }),
                4,
                3,
            ),
            (
                "baseline",
                Box::new(|c| {
                    c.mrn.iterations = 0;
                    c.mask.loss = false
                }),
                1,
                0,
            ),
            ("no-init", Box::new(|c| c.mask.init = false), 3, 3),
            (
                "no-update",
                Box::new(|c| {
                    c.mask.update = false;
                    c.mask.loss = false
                }),
                3,
                0,
            ),
        ];
        for (name, edit, n_logits, n_mask_logits) in variants {
            let mut c = base.clone();
            edit(&mut c);
            // The keys the switch leaves without effect go, as the ablation's variants remove them.
            let c = c.without_ineffective_keys();
            c.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
            let model = MonoMrn::init(&c, &device);
            let out = model.forward(&batch(&c, 1, &device), ForwardOptions::default());
            assert_eq!(out.logits.len(), n_logits, "{name}");
            assert_eq!(out.mask_logits.len(), n_mask_logits, "{name}");
            if name == "untied3" {
                assert_eq!(model.mrn.as_ref().map(|m| m.grus.len()), Some(3));
            }
        }
    }

    /// A batch without depth for a `file` config is rejected with the field named.
    #[test]
    fn missing_depth_is_reported() {
        let device = Device::flex();
        let mut c = tiny();
        c.depth.source = DepthSource::File;
        let model = MonoMrn::init(&c, &device);
        let mut b = batch(&c, 1, &device);
        b.depth_m = None;
        let e = model.check_batch(&b).unwrap_err().to_string();
        assert!(e.contains("depth.source = File"), "{e}");
    }

    /// `encoder.pretrained` loads torchvision weights into the backbone (a narrow torchvision-keyed fixture
    /// here); a missing file is an error naming it; no file configured loads nothing.
    #[test]
    fn pretrained_encoder_loads_from_the_config() {
        let device = Device::flex();
        let mut c = tiny();
        assert!(
            MonoMrn::init(&c, &device)
                .load_pretrained_encoder()
                .unwrap()
                .is_none()
        );
        c.encoder.block = crate::config::BlockKind::Basic;
        c.encoder.layers = [1, 1, 1, 1];
        c.encoder.base_width = 4;
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/resnet-keys");
        c.encoder.pretrained = Some(format!("{dir}/resnet-basic.pth").into());
        let report = MonoMrn::init(&c, &device)
            .load_pretrained_encoder()
            .unwrap()
            .unwrap();
        assert_eq!(report.applied + report.ignored, 74);
        c.encoder.pretrained = Some(format!("{dir}/absent.pth").into());
        let e = MonoMrn::init(&c, &device)
            .load_pretrained_encoder()
            .unwrap_err()
            .to_string();
        assert!(e.contains("absent.pth"), "{e}");
    }
}
