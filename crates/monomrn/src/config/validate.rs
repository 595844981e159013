//! [`MonoMrnConfig::validate`]: every field's range, the conflicts between fields, and the keys that are set
//! where nothing reads them.

use super::{
    CoarseGradient, ConfigError, ConvKind, DapFront, DepthSource, EncoderSection, GrowRule,
    GruKind, InitProbability, MaskLossSteps, MaskSection, MonoMrnConfig, MrnHead, MrnSection,
    OptimizerKind, ProjectionKind, ProjectionSection, ScalOutputs, TopK, TrainSection, defaults,
};

/// The dotted names of an encoder section's fields, for its errors.
struct EncoderFields {
    base_width: &'static str,
    feature_channels: &'static str,
    input_downsample: &'static str,
    layers: [&'static str; 4],
}

const ENCODER_FIELDS: EncoderFields = EncoderFields {
    base_width: "encoder.base_width",
    feature_channels: "encoder.feature_channels",
    input_downsample: "encoder.input_downsample",
    layers: [
        "encoder.layers[0]",
        "encoder.layers[1]",
        "encoder.layers[2]",
        "encoder.layers[3]",
    ],
};

const DEPTH_ENCODER_FIELDS: EncoderFields = EncoderFields {
    base_width: "depth.encoder.base_width",
    feature_channels: "depth.encoder.feature_channels",
    input_downsample: "depth.encoder.input_downsample",
    layers: [
        "depth.encoder.layers[0]",
        "depth.encoder.layers[1]",
        "depth.encoder.layers[2]",
        "depth.encoder.layers[3]",
    ],
};

fn positive(field: &'static str, value: usize) -> Result<(), ConfigError> {
    if value == 0 {
        return Err(ConfigError::OutOfRange {
            field,
            value: 0.0,
            expected: "a positive integer",
        });
    }
    Ok(())
}

/// `value <= max`: the sizes a config may ask for are bounded so that a typo (an extra zero, a pasted number)
/// is one line naming the field instead of an allocation that takes the machine down.
fn at_most(
    field: &'static str,
    value: usize,
    max: usize,
    expected: &'static str,
) -> Result<(), ConfigError> {
    if value <= max {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            field,
            value: value as f64,
            expected,
        })
    }
}

/// The most memory one 3D feature map of a batch may take (the network holds a few dozen of them).
const MAX_FEATURE_MAP_BYTES: usize = 4 << 30;
/// Most epochs a run may have (the step count must stay far from `u64`'s end, where the LR schedule wraps).
pub const MAX_EPOCHS: usize = 1_000_000;

fn in_range(
    field: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), ConfigError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            field,
            value,
            expected,
        })
    }
}

impl MonoMrnConfig {
    /// Checks every field; the error names the first bad one.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`], [`ConfigError::WrongLength`] or [`ConfigError::Conflict`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_dataset_and_grid()?;
        self.check_encoder()?;
        self.check_depth()?;
        self.check_coarse()?;
        self.check_mrn_and_mask()?;
        self.check_train()?;
        self.check_feature_map()?;
        self.check_effect()
    }

    /// Every key of [`OPTIONAL_KEYS`] that is set where the rest of the config gives it no effect is an
    /// error naming it, so that a config never says more than the model it builds.
    fn check_effect(&self) -> Result<(), ConfigError> {
        if self.mrn.head == MrnHead::Own && self.mrn.coarse_gradient == CoarseGradient::MrnOnly {
            return Err(ConfigError::Conflict {
                field: "mrn.coarse_gradient",
                other: "mrn.head",
                reason: "with an own head no shared head reads h_t, so \"mrn-only\" is \"stopped\": set that",
            });
        }
        for key in OPTIONAL_KEYS {
            if let (true, Some(reason)) = ((key.is_set)(self), (key.moot)(self)) {
                return Err(ConfigError::NoEffect {
                    field: key.field,
                    reason,
                });
            }
        }
        Ok(())
    }

    /// The config with every key that has no effect removed (the upgrade of configs stored by earlier
    /// versions, which wrote every key).
    pub fn without_ineffective_keys(mut self) -> Self {
        for key in OPTIONAL_KEYS {
            if (key.moot)(&self).is_some() {
                (key.clear)(&mut self);
            }
        }
        self
    }
}

/// A key that only some configs read: when it is unset its default applies where it has an effect.
pub struct OptionalKey {
    /// Dotted path.
    pub field: &'static str,
    /// Whether the config sets it.
    is_set: fn(&MonoMrnConfig) -> bool,
    /// Unsets it.
    clear: fn(&mut MonoMrnConfig),
    /// Sets it to the value in effect.
    resolve: fn(&mut MonoMrnConfig),
    /// Why it has no effect in this config, if it has none.
    moot: fn(&MonoMrnConfig) -> Option<&'static str>,
}

impl OptionalKey {
    /// Whether `config` sets the key.
    pub fn is_set_in(&self, config: &MonoMrnConfig) -> bool {
        (self.is_set)(config)
    }

    /// Why the key has no effect in `config` (e.g. `with mask.loss = false`), `None` where it has one.
    pub fn no_effect_in(&self, config: &MonoMrnConfig) -> Option<&'static str> {
        (self.moot)(config)
    }

    /// Sets the key in `config` to the value in effect (its default when unset), so that configs can be
    /// compared by what they build.
    pub fn resolve_in(&self, config: &mut MonoMrnConfig) {
        (self.resolve)(config)
    }
}

const NO_MRN: &str = "with mrn.iterations = 0";

fn without_mrn(c: &MonoMrnConfig) -> Option<&'static str> {
    (c.mrn.iterations == 0).then_some(NO_MRN)
}

fn without_mask_loss(c: &MonoMrnConfig) -> Option<&'static str> {
    without_mrn(c).or((!c.mask.loss).then_some("with mask.loss = false"))
}

/// One row per optional key, `section.key in Section: Type = DEFAULT, moot: WHY;`, gives both the accessor
/// `Section::key` (the value in effect: the key, or `defaults::DEFAULT` when unset) and the key's entry of
/// [`OPTIONAL_KEYS`], so that the defaults, the refusal of keys without effect and the tests read one list.
macro_rules! optional_keys {
    ($(
        $section:ident . $key:ident in $owner:ident : $value:ty = $default:ident, moot: $moot:expr;
    )+) => {
        $(
            impl $owner {
                #[doc = concat!(
                    "`", stringify!($key), "`, or its default ([`defaults::",
                    stringify!($default), "`])."
                )]
                pub fn $key(&self) -> $value {
                    self.$key.unwrap_or(defaults::$default)
                }
            }
        )+

        /// Every key that some configs do not read, with the settings under which it has no effect (found by
        /// reading where each is used: the optimiser, the GRU step, the projection, the mask and the losses).
        pub const OPTIONAL_KEYS: &[OptionalKey] = &[$(
            OptionalKey {
                field: concat!(stringify!($section), ".", stringify!($key)),
                is_set: |c| c.$section.$key.is_some(),
                clear: |c| c.$section.$key = None,
                resolve: |c| c.$section.$key = Some(c.$section.$key()),
                moot: $moot,
            },
        )+];
    };
}

optional_keys! {
    train.momentum in TrainSection: f64 = MOMENTUM,
        moot: |c| {
            (c.train.optimizer != OptimizerKind::Sgd).then_some("unless train.optimizer = \"sgd\"")
        };
    mrn.conv in MrnSection: ConvKind = CONV,
        moot: |c| {
            without_mrn(c).or((c.mrn.gru != GruKind::MaskedSparse)
                .then_some("unless mrn.gru = \"masked-sparse\" (dense cells convolve every voxel)"))
        };
    mrn.grow in MrnSection: GrowRule = GROW,
        moot: |c| {
            let grows = c.mrn.gru == GruKind::MaskedSparse && c.mrn.conv() == ConvKind::Mixed;
            without_mrn(c).or((!grows).then_some(
                "unless mrn.gru = \"masked-sparse\" and mrn.conv = \"mixed\" \
                 (nothing else grows the active set)",
            ))
        };
    projection.dap_front in ProjectionSection: DapFront = DAP_FRONT,
        moot: |c| {
            without_mrn(c).or((c.projection.mrn != ProjectionKind::DistanceAttention)
                .then_some("unless projection.mrn = \"distance-attention\""))
        };
    mask.init_probability in MaskSection: InitProbability = INIT_PROBABILITY,
        moot: |c| without_mrn(c).or((!c.mask.init).then_some("with mask.init = false"));
    mask.top_k in MaskSection: TopK = TOP_K,
        moot: |c| without_mrn(c).or((!c.mask.update).then_some("with mask.update = false"));
    mask.detach_input in MaskSection: bool = DETACH_INPUT, moot: without_mask_loss;
    train.gamma_mask in TrainSection: f64 = GAMMA_MASK, moot: without_mask_loss;
    train.mask_loss_steps in TrainSection: MaskLossSteps = MASK_LOSS_STEPS, moot: without_mask_loss;
    train.scal_outputs in TrainSection: ScalOutputs = SCAL_OUTPUTS,
        moot: |c| (!c.train.scal_loss).then_some("with train.scal_loss = false");
    train.frustum_size in TrainSection: usize = FRUSTUM_SIZE,
        moot: |c| (!c.train.frustum_loss).then_some("with train.frustum_loss = false");
}

impl MonoMrnConfig {
    /// Last, so that a single absurd field is named by its own check first.
    fn check_feature_map(&self) -> Result<(), ConfigError> {
        let voxels: usize = self.grid.dims.iter().product();
        // The widest 3D feature map of a batch.
        let widest = [
            self.encoder.feature_channels,
            self.coarse.channels[0],
            self.mrn.hidden_channels,
            self.mrn.input_channels,
            self.dataset.num_classes,
        ]
        .into_iter()
        .max()
        .unwrap_or(1);
        let bytes = voxels
            .saturating_mul(widest)
            .saturating_mul(self.train.batch_size)
            .saturating_mul(4);
        if bytes > MAX_FEATURE_MAP_BYTES {
            return Err(ConfigError::Conflict {
                field: "grid.dims",
                other: "the channel counts and train.batch_size",
                reason: "one 3D feature map of a batch would take more than 4 GiB",
            });
        }
        Ok(())
    }

    fn check_dataset_and_grid(&self) -> Result<(), ConfigError> {
        let d = &self.dataset;
        in_range(
            "dataset.num_classes",
            d.num_classes as f64,
            d.num_classes >= 2,
            "at least 2 (empty and one class)",
        )?;
        at_most(
            "dataset.num_classes",
            d.num_classes,
            255,
            "at most 255 (labels are bytes and 255 is the ignore label)",
        )?;
        positive("dataset.image_size[0]", d.image_size[0])?;
        positive("dataset.image_size[1]", d.image_size[1])?;
        at_most(
            "dataset.image_size[0]",
            d.image_size[0],
            8192,
            "at most 8192 pixels",
        )?;
        at_most(
            "dataset.image_size[1]",
            d.image_size[1],
            8192,
            "at most 8192 pixels",
        )?;
        for (i, field) in ["grid.dims[0]", "grid.dims[1]", "grid.dims[2]"]
            .into_iter()
            .enumerate()
        {
            positive(field, self.grid.dims[i])?;
            at_most(
                field,
                self.grid.dims[i],
                1024,
                "at most 1024 voxels per axis",
            )?;
        }
        let v = self.grid.voxel_size_m;
        in_range(
            "grid.voxel_size_m",
            f32_value(v),
            v > 0.0,
            "a positive length in metres",
        )?;
        positive("grid.eval_upsample", self.grid.eval_upsample)?;
        let f = self.grid.eval_upsample;
        in_range(
            "grid.eval_upsample",
            f as f64,
            f.is_power_of_two(),
            "a power of two (1, 2, 4, ...)",
        )?;
        at_most("grid.eval_upsample", f, 8, "at most 8")?;
        let voxels: usize = self.grid.dims.iter().product();
        at_most(
            "grid.dims",
            voxels * f.pow(3),
            1 << 26,
            "at most 2^26 voxels on the evaluation grid (KITTI's has 2^21)",
        )?;
        Ok(())
    }

    /// The encoder, and whether the image survives its stride.
    fn check_encoder(&self) -> Result<(), ConfigError> {
        self.check_encoder_section(&self.encoder, &ENCODER_FIELDS)
    }

    /// `[encoder]` or `[depth.encoder]`, its errors naming the section's fields.
    fn check_encoder_section(
        &self,
        e: &EncoderSection,
        f: &EncoderFields,
    ) -> Result<(), ConfigError> {
        let d = &self.dataset;
        positive(f.base_width, e.base_width)?;
        positive(f.feature_channels, e.feature_channels)?;
        positive(f.input_downsample, e.input_downsample)?;
        for (i, field) in f.layers.into_iter().enumerate() {
            positive(field, e.layers[i])?;
            at_most(field, e.layers[i], 64, "at most 64 blocks per stage")?;
        }
        at_most(f.base_width, e.base_width, 512, "at most 512 channels")?;
        at_most(
            f.feature_channels,
            e.feature_channels,
            1024,
            "at most 1024 channels",
        )?;
        at_most(f.input_downsample, e.input_downsample, 64, "at most 64")?;
        let min_side = d.image_size[0].min(d.image_size[1]);
        if min_side < e.input_downsample * crate::model::encoder::ENCODER_STRIDE {
            return Err(ConfigError::Conflict {
                field: f.input_downsample,
                other: "dataset.image_size",
                reason: "the downsampled image must be at least 32 pixels (the encoder's stride) per side",
            });
        }
        Ok(())
    }

    fn check_depth(&self) -> Result<(), ConfigError> {
        let staged = self.depth.source == DepthSource::Stage;
        match &self.depth.encoder {
            Some(e) if staged => self.check_encoder_section(e, &DEPTH_ENCODER_FIELDS)?,
            None if staged => {
                return Err(ConfigError::Conflict {
                    field: "depth.encoder",
                    other: "depth.source",
                    reason: "the \"stage\" source needs a [depth.encoder] section (its network)",
                });
            }
            _ => {}
        }
        let unread = [
            ("depth.encoder", self.depth.encoder.is_some()),
            ("depth.stage", self.depth.stage.is_some()),
            ("depth.camera_rays", self.depth.camera_rays),
        ];
        if let Some((field, _)) = unread.into_iter().find(|&(_, set)| set && !staged) {
            return Err(ConfigError::NoEffect {
                field,
                reason: "unless depth.source = \"stage\"",
            });
        }
        let r = self.depth.rms_error_m;
        in_range(
            "depth.rms_error_m",
            f32_value(r),
            r >= 0.0,
            "a non-negative length in metres",
        )?;
        let m = self.depth.max_depth_m;
        in_range(
            "depth.max_depth_m",
            f32_value(m),
            m > 0.0,
            "a positive length in metres",
        )?;
        if let Some(m) = self.depth.carve_margin_m {
            in_range(
                "depth.carve_margin_m",
                f32_value(m),
                m >= 0.0,
                "a non-negative length in metres",
            )?;
        }
        Ok(())
    }

    fn check_coarse(&self) -> Result<(), ConfigError> {
        let c = &self.coarse;
        for (i, field) in [
            "coarse.channels[0]",
            "coarse.channels[1]",
            "coarse.channels[2]",
        ]
        .into_iter()
        .enumerate()
        {
            positive(field, c.channels[i])?;
            at_most(field, c.channels[i], 1024, "at most 1024 channels")?;
        }
        positive("coarse.aic_modules_per_block", c.aic_modules_per_block)?;
        at_most(
            "coarse.aic_modules_per_block",
            c.aic_modules_per_block,
            64,
            "at most 64",
        )?;
        if c.aic_kernels.is_empty() {
            return Err(ConfigError::WrongLength {
                field: "coarse.aic_kernels",
                expected: 3,
                actual: 0,
            });
        }
        for &k in &c.aic_kernels {
            in_range(
                "coarse.aic_kernels",
                k as f64,
                k % 2 == 1,
                "odd kernel sizes",
            )?;
            at_most("coarse.aic_kernels", k, 31, "kernel sizes of at most 31")?;
        }
        positive("coarse.attention_reduction", c.attention_reduction)
    }

    /// The MRN and its mask, and the one combination of mask switches that leaves the mask loss nothing to
    /// supervise.
    fn check_mrn_and_mask(&self) -> Result<(), ConfigError> {
        let g = &self.mrn;
        positive("mrn.hidden_channels", g.hidden_channels)?;
        positive("mrn.input_channels", g.input_channels)?;
        positive("mrn.input_bottleneck_channels", g.input_bottleneck_channels)?;
        positive("mask.hidden_channels", self.mask.hidden_channels)?;
        for (field, value) in [
            ("mrn.hidden_channels", g.hidden_channels),
            ("mrn.input_channels", g.input_channels),
            ("mrn.input_bottleneck_channels", g.input_bottleneck_channels),
            ("mask.hidden_channels", self.mask.hidden_channels),
        ] {
            at_most(field, value, 1024, "at most 1024 channels")?;
        }
        at_most("mrn.iterations", g.iterations, 64, "at most 64 iterations")?;

        let k = &self.mask;
        let t = k.threshold;
        in_range(
            "mask.threshold",
            f32_value(t),
            (0.0..=1.0).contains(&t),
            "a probability in [0, 1]",
        )?;
        in_range(
            "mask.dropout",
            k.dropout,
            (0.0..1.0).contains(&k.dropout),
            "a probability in [0, 1)",
        )?;
        if let TopK::Fraction(f) = k.top_k() {
            in_range(
                "mask.top_k.fraction",
                f,
                (0.0..=1.0).contains(&f),
                "a fraction in [0, 1]",
            )?;
        }
        if k.loss && !k.update && k.init {
            return Err(ConfigError::Conflict {
                field: "mask.loss",
                other: "mask.update",
                reason: "the mask loss supervises the mask updater, which runs only when mask.update = true \
                         or mask.init = false",
            });
        }
        Ok(())
    }

    fn check_train(&self) -> Result<(), ConfigError> {
        let tr = &self.train;
        in_range("train.lr", tr.lr, tr.lr > 0.0, "a positive learning rate")?;
        in_range(
            "train.poly_power",
            tr.poly_power,
            tr.poly_power >= 0.0,
            "non-negative",
        )?;
        in_range(
            "train.momentum",
            tr.momentum(),
            (0.0..1.0).contains(&tr.momentum()),
            "in [0, 1)",
        )?;
        in_range(
            "train.weight_decay",
            tr.weight_decay,
            tr.weight_decay >= 0.0,
            "non-negative",
        )?;
        positive("train.epochs", tr.epochs)?;
        at_most("train.epochs", tr.epochs, MAX_EPOCHS, "at most 1,000,000")?;
        positive("train.batch_size", tr.batch_size)?;
        at_most("train.batch_size", tr.batch_size, 1024, "at most 1024")?;
        in_range(
            "train.gamma_ssc",
            tr.gamma_ssc,
            tr.gamma_ssc > 0.0 && tr.gamma_ssc <= 1.0,
            "in (0, 1]",
        )?;
        in_range(
            "train.gamma_mask",
            tr.gamma_mask(),
            tr.gamma_mask() > 0.0 && tr.gamma_mask() <= 1.0,
            "in (0, 1]",
        )?;
        positive("train.frustum_size", tr.frustum_size())?;
        at_most(
            "train.frustum_size",
            tr.frustum_size(),
            64,
            "at most 64 tiles per side",
        )
    }
}

/// An f32 field as the f64 its shortest decimal denotes, so errors print `1.6`, not `1.600000023841858`.
fn f32_value(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(f64::from(v))
}
