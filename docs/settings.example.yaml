# Every setting of cvae-reloc at its default, generated from the declarations by `reloc config --example`
# (tests/test_settings.py fails when this file and the code disagree: regenerate it, do not edit it).
# Above each field its description, after it what it takes.
#
# model, train, sample: what `reloc train --config FILE` reads (any subset, applied on the --preset recipe).
# filter: what `--filter-config FILE` of `reloc localize` and `reloc kidnap` reads (its fields, at the top level).
# localize, recording, kidnap, demo: the settings of those runs (set by the commands' flags); their filter and
# localization are the sections above.

# The pose posterior's network: backbone, image feature, latent, encoder, decoder, importance critic.
model:
  # the ResNet (torchvision layout; resnet10: one block per stage)
  backbone: resnet18  # one of resnet10, resnet18, resnet34
  # channels of the first stage (64 = torchvision); stages use 1x, 2x, 4x, 8x
  base_width: 64  # an integer >= 1
  # last feature map to feature vector: global average, or flattened and projected
  pooling: avg  # one of avg, flatten
  # CoordConv: append x, y pixel coordinates in [-1, 1] as input channels
  coord_channels: false  # true or false
  # projection width of the "flatten" head ("avg" gives 8 x base_width)
  feature_dim: 512  # an integer >= 1
  # d, the size of z
  latent_dim: 4  # an integer >= 1
  # image features and z are each mapped to this width, then added
  embed_dim: 64  # an integer >= 1
  # width of the decoder and encoder MLPs
  hidden_dim: 128  # an integer >= 1
  # Linear+ReLU layers after the sum, before the 9-D output layer
  decoder_depth: 5  # an integer >= 1
  # Linear+ReLU layers of q(z|y) before the (mu, log sigma^2) output layer
  encoder_depth: 5  # an integer >= 1
  # what the encoder sees: q(z | y) or q(z | x, y)
  encoder_input: pose  # one of pose, pose+image
  # decoded translation: world frame, or world plus camera-frame part
  translation_head: world  # one of world, world+camera
  # layers of the importance critic (0: no critic)
  critic_depth: 0  # an integer >= 0
  # square crop fed to the network
  image_size: 224  # an integer >= 1
  # images are first resized so that their shortest edge has this length (>= image_size)
  resize_size: 256  # an integer

# Optimisation, losses, the importance critic's training, augmentation, view synthesis, validation.
train:
  # optimisation steps (the paper does not state its count)
  iters: 30000  # an integer >= 1
  # images per step per process
  batch_size: 16  # an integer >= 1
  # AdamW learning rate
  lr: 0.0001  # a number > 0
  # learning-rate schedule (cosine: down to lr_min_ratio * lr)
  lr_schedule: constant  # one of constant, cosine
  # where the cosine schedule ends, relative to lr
  lr_min_ratio: 0.02  # a fraction in [0, 1]
  # linear learning-rate warm-up steps
  lr_warmup_iters: 0  # an integer >= 0
  # decoupled weight decay (AdamW)
  weight_decay: 0.001  # a number
  # weight of KL(q(z|y) || N(0, I)) after warm-up
  beta: 0.3  # a number > 0
  # beta is 0 before this iteration ...
  beta_warmup_start: 1000  # an integer
  # ... then rises linearly to beta over this many iterations
  beta_warmup_iters: 4000  # an integer
  # shorter runs scale the beta warm-up by iters / this
  schedule_reference_iters: 10000  # an integer >= 1
  # weight of ||R_hat - R||_F
  lambda_r: 1.0  # a number > 0
  # weight of ||t_hat - t||_2 in the normalised scene frame
  lambda_t: 4.0  # a number > 0
  # M, reparameterised samples of z ~ q(z|y) per training image
  latent_samples: 1000  # an integer >= 1
  # share of training views drawn among those with no landmark in sight
  ambiguous_fraction: 0.0  # a fraction in [0, 1)
  # weight of the importance critic's InfoNCE loss
  critic_weight: 1.0  # a number >= 0
  # prior-decoded poses each true pose competes with
  critic_negatives: 64  # an integer >= 1
  # jitter of the critic's candidate poses, normalised units per axis
  critic_jitter_t: 0.0125  # a number >= 0
  # the same for rotation, degrees per axis
  critic_jitter_deg: 3.0  # a number >= 0
  # steps of a critic-only stage after the CVAE's (0: none)
  critic_iters: 0  # an integer >= 0
  # learning rate of the critic stage (cosine-decayed)
  critic_lr: 0.001  # a number > 0
  # views the critic stage draws its batches from (0: a fresh batch every step)
  critic_pool: 0  # an integer >= 0
  # photometric jitter of training batches
  augment:
    # multiply by a factor in [1 - b, 1 + b]
    brightness: 0.3  # a number
    # blend towards the image mean by a factor in [1 - c, 1 + c]
    contrast: 0.3  # a number
    # blend towards grey by a factor in [1 - s, 1 + s]
    saturation: 0.3  # a number
    # per-channel gain in [1 - g, 1 + g] (a small colour cast)
    color_gain: 0.05  # a number
    # probability of a Gaussian blur per image
    blur_prob: 0.5  # a number
    # blur sigma drawn uniformly in [0.1, max] pixels
    blur_sigma_max: 1.5  # a number
    # random crop of image_size in training (centre crop when false)
    random_crop: true  # true or false
  # views synthesised around the recorded poses (off: none)
  synthesis:
    # none; the camera turned about its centre; or turned and moved (needs depth)
    mode: 'off'  # one of off, rotation, depth
    # share of the training images replaced by a synthesised view
    fraction: 0.5  # a fraction in [0, 1]
    # std of the camera's displacement per axis, m (the paper's 10 cm; "depth" only)
    sigma_t_m: 0.1  # a number >= 0
    # std of the camera's rotation per axis, degrees (the paper's 10)
    sigma_deg: 10.0  # a number >= 0
    # a view with fewer valid pixels is rejected (the recorded frame kept)
    min_valid: 0.5  # a fraction in [0, 1]
  # precision of the ResNet during training
  backbone_precision: fp32  # one of fp32, bf16, auto
  # iterations between validation recalls (0: never)
  val_every: 1000  # an integer
  # held-out images used for validation
  val_size: 100  # an integer >= 1
  # posterior samples per validation image
  val_samples: 200  # an integer >= 1
  # recall's gamma during validation
  val_gamma: 0.1  # a fraction in (0, 1]
  # iterations between atomic checkpoints (one is always written at the end)
  ckpt_every: 1000  # an integer >= 1
  # iterations between progress-bar updates
  log_every: 10  # an integer >= 1
  # seeds every random generator (poses, augmentation, latents, initialisation)
  seed: 0  # an integer

# How a trained model is sampled by default; stored in its checkpoint, overridden by command-line flags.
sample:
  # K > 1: keep n of K x n prior samples by the importance critic; 1: plain
  importance_factor: 1  # an integer >= 1

# The particle filter: particles, motion and measurement models, re-injection, resampling, estimate.
filter:
  # N, the number of particles
  n_particles: 2000  # an integer >= 1
  # threads for the KDE rows (numpy releases the GIL); 2 pays only on idle cores
  n_threads: 1  # an integer >= 1
  # numpy's BLAS threads during a step (threadpoolctl); null: leave them alone
  blas_threads: 1  # null or an integer >= 1
  # the motion model's noise
  motion:
    # rotation noise per radian of rotation
    alpha1: 0.05  # a number
    # rotation noise (rad) per metre of translation
    alpha2: 0.02  # a number
    # translation noise per metre of translation
    alpha3: 0.05  # a number
    # translation noise (m) per radian of rotation
    alpha4: 0.01  # a number
    # added in quadrature: diffusion even for a zero increment, m
    floor_trans_m: 0.01  # a number
    # the same for rotation, degrees
    floor_rot_deg: 0.5  # a number
    # translation sigma without odometry (T_prev_cur None), m
    no_odometry_trans_m: 0.05  # a number
    # rotation sigma without odometry, degrees
    no_odometry_rot_deg: 3.0  # a number
    # translation random walk over a gap of known duration, m per sqrt(s)
    no_odometry_trans_m_per_sqrt_s: 0.2  # a number
    # rotation random walk over such a gap, degrees per sqrt(s)
    no_odometry_rot_deg_per_sqrt_s: 12.0  # a number
  # h: std of the Gaussian translation kernel, m
  bandwidth_trans_m: 0.15  # a number > 0
  # s: std (small angles) of the chordal rotation kernel, degrees
  bandwidth_rot_deg: 8.0  # a number > 0
  # eps: mixture weight of the outlier term of the likelihood
  outlier_weight: 0.2  # a number in (0, 1)
  # eps of an ambiguous frame (null: outlier_weight on every frame)
  ambiguous_outlier_weight: null  # null or a number in (0, 1)
  # Augmented MCL's averages read ambiguous frames with outlier_weight as the floor
  ambiguous_lost_signal_base: true  # true or false
  # ambiguous floor only while 1 - w_fast / w_slow is at most this (null: always)
  ambiguous_floor_max_lost: null  # null or a number in [0, 1]
  # a frame is ambiguous when its largest sample mode holds under this share (for ambiguous_outlier_weight)
  ambiguous_top_share: 0.9  # a number in [0, 1]
  # beta: weights use l^beta (tempering; see the module docstring)
  likelihood_power: 0.3  # a number in (0, 1]
  # random subset of the samples used by the KDE (null: all)
  kde_max_samples: 256  # null or an integer >= 1
  # mode balancing: a mode enters as (share / largest share) ** this; 1: the plain KDE
  mode_weight_power: 0.25  # a number in [0, 1]
  # mode balancing: translation cell of a mode, m
  mode_cell_m: 0.3  # a number > 0
  # mode balancing: rotations further apart split a mode, degrees
  mode_rot_deg: 30.0  # a number > 0
  # mode balancing: modes under this share of the samples are scaled down
  mode_min_fraction: 0.05  # a number in (0, 1]
  # samples at which the KDE's own mean density p_bar is estimated
  kde_n_reference: 64  # an integer >= 1
  # reject (FilterError) sample rotations that are not rotations
  check_rotations: true  # true or false
  # max |R^T R - I| accepted by that check
  rotation_tol: 0.01  # a number > 0
  # initial / injected particles: samples perturbed by this many kernel bandwidths
  seed_spread_scale: 0.5  # a number >= 0
  # re-injection rule: Augmented MCL, a constant fraction, or none
  injection: augmented  # one of augmented, constant, none
  # rate of the slow running average of the mean likelihood (~50 frames)
  alpha_slow: 0.02  # a number in (0, 1]
  # rate of the fast running average (~3 frames)
  alpha_fast: 0.3  # a number in (0, 1]
  # fraction injected every step ("constant"; added in "augmented")
  constant_injection: 0.0  # a number in [0, 1]
  # never replace more than this fraction of the particles in one step
  max_injection: 0.5  # a number in [0, 1]
  # ambiguity gate: inject only from frames whose largest proposal mode holds this share (0: off)
  injection_min_top_share: 0.9  # a number in [0, 1]
  # evidence rule: consecutive unambiguous frames naming one place before a lost filter injects (0: off)
  injection_evidence_frames: 0  # an integer >= 0
  # evidence rule: the place may move this much from frame to frame, m
  evidence_gate_m: 0.3  # a number > 0
  # evidence rule: ... and this much in rotation, degrees
  evidence_gate_deg: 20.0  # a number > 0
  # evidence rule: inject only where the belief holds under this share of its weight
  injection_max_belief_support: 0.1  # a number in [0, 1]
  # evidence rule: ... within this distance of the place, m
  belief_gate_m: 0.3  # a number > 0
  # evidence rule: a fast mean likelihood under this also counts as lost (0: off)
  lost_likelihood: 0.0  # a number in [0, 1]
  # evidence rule: fraction of the particles injected at the place the evidence names
  evidence_injection: 0.25  # a number in [0, 1]
  # evidence rule: Augmented MCL's own injections also wait for the evidence
  augmented_needs_evidence: true  # true or false
  # resampling algorithm
  resample_method: systematic  # one of systematic, stratified, multinomial, residual
  # "numpy" (vectorised, same draws) or "filterpy" (see resample.py)
  resample_backend: numpy  # one of numpy, filterpy
  # resample when ESS < this * N
  ess_threshold: 0.5  # a number in [0, 1]
  # translation grid cell for clustering particles into hypotheses, m
  cluster_cell_m: 0.3  # a number > 0
  # rotations further apart than this split a translation cluster, degrees
  cluster_rot_deg: 30.0  # a number > 0
  # lighter grid cells do not connect clusters (stray particles)
  cluster_min_cell_weight: 0.001  # a number in [0, 1]
  # hypotheses lighter than this are not reported / counted
  hypothesis_min_weight: 0.02  # a number in [0, 1]
  # converged: top hypothesis weight >= this ...
  converged_weight: 0.8  # a number in [0, 1]
  # ... and its translation std (largest axis) < this, m
  converged_trans_std_m: 0.3  # a number > 0
  # the estimate continuing the previous one stays while it weighs this much of the heaviest (0: off)
  estimate_persistence: 0.5  # a number in [0, 1]
  # ... continuing: within this distance, m
  persistence_gate_m: 0.5  # a number > 0
  # ... and this rotation, degrees
  persistence_gate_deg: 30.0  # a number > 0

# A localization run: posterior sampling, the proposal, the metrics' thresholds, the filter.
localize:
  # M: posterior samples drawn per frame (measurement and proposal)
  n_samples: 1000  # an integer
  # > 1: resample that many times the samples with the importance critic; null: the checkpoint's own setting
  importance_factor: null  # null or an integer
  # where seeds and re-injected particles come from
  proposal: cvae  # one of cvae, uniform
  # seeds the filter, the uniform proposal and the posterior's latents
  seed: 0  # an integer
  # uniform proposal: yaw about world z, or any rotation
  uniform_rotation: yaw  # one of yaw, full
  # convergence / recovery: error under the thresholds for this many frames
  hold_frames: 20  # an integer
  # a ground-truth jump this much larger than the odometry's counts as a kidnapping, m (0: off)
  kidnap_jump_m: 0.5  # a number >= 0
  # the same for rotation, degrees (0: off)
  kidnap_jump_deg: 30.0  # a number >= 0
  # translation error threshold of the metrics, m
  t_thresh_m: 0.3  # a number
  # rotation error threshold of the metrics, degrees
  r_thresh_deg: 20.0  # a number
  # temper each frame's likelihood by the image's familiarity (calibrated checkpoints)
  use_confidence: true  # true or false
  # fit the filter's kernel and likelihood power to the model's measured error (calibrated checkpoints)
  use_measurement_noise: true  # true or false
  # play the sequence at its own stamps, dropping the frames that come while the filter is busy
  realtime: false  # true or false
  # real-time playback speed: > 1 plays faster than recorded
  realtime_speed: 1.0  # a number > 0
  # seed the filter here at the first frame (null: from the first image's samples)
  initial_pose: null  # null or a mapping of InitialPoseSetting fields
  # re-seed at the recording's own initial poses (a bag's /initialpose)
  use_initial_poses: true  # true or false

# The Rerun recording: what it draws and how large, how often the heavy entities, how its file is guarded.
recording:
  # camera images are stored as JPEG of this quality
  jpeg_quality: 90  # an integer in 0..100
  # distance of the drawn image plane from the camera centre, m
  frustum_depth_m: 0.25  # a number
  # radius of a CVAE sample point, screen pixels
  sample_radius_px: 2.5  # a number
  # radius of a particle point, screen pixels
  particle_radius_px: 1.5  # a number
  # half-width of trajectory lines and hypothesis arrows, screen pixels
  line_radius_px: 1.25  # a number
  # orientation triads drawn for the highest-weight hypotheses
  max_hypotheses: 5  # an integer
  # triad arm length of the best hypothesis (others scale with weight), m
  hypothesis_axis_m: 0.3  # a number
  # a larger scene texture is downsampled to this longest side
  max_texture_px: 2048  # an integer
  # world axes drawn at the origin, m
  axes_length_m: 1.0  # a number
  # opacity of the textured scene plane
  ceiling_alpha: 255  # an integer in 0..255
  # stop with an error while less than this much space is left, MB
  min_free_mb: 8.0  # a number
  # close(): the longest wait for the writer; past it the writer is wedged, s
  flush_timeout_s: 60.0  # a number
  # log image, samples, particles and hypotheses every this many frames (and at events)
  heavy_every: 1  # an integer >= 1
  # trajectory points per closed block (see the module doc)
  track_block_frames: 128  # an integer >= 1

# The kidnapped-robot experiment: how many runs of which length, kidnapped where, localized how.
kidnap:
  # kidnapped sequences, each run under every proposal setup
  runs: 10  # an integer
  # frames per run
  frames: 300  # an integer
  # the frame of the kidnapping (null: half-way)
  kidnap_at: null  # null or an integer
  # sequence seeds first_seed .. first_seed + runs - 1 (not those used for tuning)
  first_seed: 1000  # an integer

# The demo: the scene, the recipe --retrain trains, the test sequence, the single-image evaluation.
demo:
  # the synthetic scene
  scene: ceiling  # text
  # its layout
  layout_seed: 0  # an integer
  # what retrain trains (the shipped checkpoint was trained with it)
  recipe: demo  # text
  # with retrain: TrainConfig fields replaced on the recipe's
  train_overrides: {}  # a mapping
  # the test sequence (never used for training or tuning)
  sequence_seed: 2040  # an integer
  # its frames
  frames: 300  # an integer
  # the frame of its kidnapping
  kidnap_at: 150  # an integer
  # held-out views of the single-image evaluation
  eval_views: 200  # an integer
  # their seed
  eval_seed: 1000  # an integer
  # seeds training (with retrain), sampling and the filter
  seed: 0  # an integer
