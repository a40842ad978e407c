"""The configuration of PosDiffNet: one flat frozen dataclass whose unset fields come from a preset.

Every field can be overridden on the command line (``-o knn_k=10``); ``-o preset=paper`` switches the defaults of
all the fields that are not given. The three presets:

- ``paper``: the dimensions the paper states (d = 256, k = 15, EdgeConv [1024, 512] and [1536, 512], four heads of
  128, dopri5 with rtol = atol = 0.01 over [0, 1] and [0, 2]); what it leaves open follows the released code.
- ``reference``: the released network as released (1024 points, no windows, the released f_BND, the patch
  diffusion on the 2048-d backbone features, fixed-step Euler with step 1, transformer width 128, ...).
- ``mini``: small enough to train on two CPU cores in well under an hour; the default, and what ships with weights.

The ablations are the same fields (``beltrami``, ``transformer_ode``, ``graph_learner``, ``rewiring``,
``use_windows``, ``transformer_kind``, ``position_embedding``); the registry's ablation classes, generated from
:data:`VARIANTS`, only change their defaults. The presets are :class:`PosDiffNetConfig` instances (:data:`PAPER`,
and :data:`REFERENCE` / :data:`MINI` derived from it with ``dataclasses.replace``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, NamedTuple

from ...errors import ConfigError
from .._common import check_fraction, check_non_negative, check_positive

Preset = Literal["paper", "reference", "mini"]

# The variants of the paper's ablation tables, the one table every list of them is read from: registry name
# "posdiffnet-KEY" (the full model: "posdiffnet"), the defaults it changes (on top of the preset, for fields the user
# does not set), the paper's row, and the name stem and description of its method class (method.py generates the
# classes; regbench.methods' table of built-ins names them).
class Variant(NamedTuple):
    changes: dict[str, Any]
    paper_row: str
    stem: str
    description: str


VARIANTS: dict[str, Variant] = {
    "full": Variant({}, "full model (with all modules)", "", ""),
    "nodiff": Variant({"beltrami": False, "transformer_ode": False}, "w/o neural ODE & Beltrami", "NoDiff",
                      "PosDiffNet without Beltrami diffusion or ODE transformer (discrete feature-position layers; "
                      "no geometric structure embedding)."),
    "gat": Variant({"graph_learner": "gat"}, "GAT + Beltrami diffusion", "GAT",
                   "PosDiffNet with GAT layers as the Beltrami diffusion's graph learner."),
    "attnknn": Variant({"graph_learner": "attnknn"}, "Self Attention & KNN + Beltrami diffusion", "AttnKNN",
                       "PosDiffNet with kNN self-attention as the Beltrami diffusion's graph learner."),
    "pointpn": Variant({"graph_learner": "pointpn"}, "Point-PN + Beltrami diffusion", "PointPN",
                       "PosDiffNet with Point-PN as the Beltrami diffusion's graph learner."),
    "featrewire": Variant({"rewiring": "feature"}, "original Beltrami rewiring", "FeatRewire",
                          "PosDiffNet with the original Beltrami rewiring (positions learnt from features)."),
    "nowindow": Variant({"use_windows": False}, "w/o window", "NoWindow",
                        "PosDiffNet without the window module (patch matching over all patches)."),
    "nobeltrami": Variant({"beltrami": False}, "w/o Beltrami diffusion", "NoBeltrami",
                          "PosDiffNet without Beltrami diffusion (the ODE transformer kept)."),
    "notransformer": Variant({"transformer_kind": "none"}, "w/o diffusion-based Transformer", "NoTransformer",
                             "PosDiffNet without the feature-position transformer."),
    "geotransformer": Variant({"transformer_kind": "geometric"}, "w/ Geometric Transformer", "GeoTransformer",
                              "PosDiffNet with GeoTransformer's geometric transformer in place of the "
                              "feature-position transformer."),
    "nobeltramiemb": Variant({"position_embedding": "coordinates"}, "w/o Beltrami embedding", "NoBeltramiEmb",
                             "PosDiffNet whose transformer sees the undiffused coordinate embedding."),
    "noode": Variant({"transformer_ode": False}, "w/o neural ODE", "NoODE",
                     "PosDiffNet with discrete transformer layers instead of the ODE (Beltrami diffusion kept)."),
    "geoemb": Variant({"position_embedding": "geometric"}, "w/ Geometric (positional) embedding", "GeoEmb",
                      "PosDiffNet with GeoTransformer's geometric structure embedding as the transformer's "
                      "position term."),
}
ABLATIONS: dict[str, dict[str, Any]] = {key: variant.changes for key, variant in VARIANTS.items()}

# The value each architecture field added after the first shipped weights had before it existed: a checkpoint
# without the field was made with this value.
LEGACY_ARCH = {"knn_self": True, "diffusion_width": "patch", "transformer_width": 0, "position_norm": True,
               "position_dynamics": "ffn", "position_embedding": "beltrami", "transformer_kind": "fp"}

ADAPTIVE_SOLVERS = ("dopri8", "dopri5", "bosh3", "fehlberg2", "adaptive_heun")
FIXED_SOLVERS = ("euler", "midpoint", "heun2", "heun3", "rk4", "explicit_adams", "implicit_adams")

# Fields that decide the parameters or what they mean; a checkpoint must agree with the run on all of them.
ARCH_FIELDS = (
    "voxel_size", "num_stages", "max_neighbors", "kpconv_radius", "kpconv_sigma", "kernel_points", "init_dim",
    "fine_stage", "fine_dim", "patch_dim", "window_voxel", "window_width", "window_k", "window_heads", "beltrami",
    "graph_learner", "rewiring", "knn_k", "edge_hidden", "position_scale", "transformer_ode", "heads",
    "transformer_hidden", "ffn_hidden", "transformer_layers", "use_windows", "position_origin", "patch_radius",
    "patch_points", "knn_self", "diffusion_width", "transformer_width", "position_norm", "position_dynamics",
    "position_embedding", "transformer_kind",
)


@dataclass(frozen=True)
class PosDiffNetConfig:
    """Options of PosDiffNet (distances in metres). ``None`` means "from the preset".

    Attributes:
        preset: ``paper``, ``reference`` or ``mini``: the defaults of every field left unset.
        device: ``cpu`` or ``cuda`` (``cuda:N``).
        checkpoint: path of a checkpoint to load; empty runs the random initialisation (and says so).
        seed: seed of the random initialisation (and of nothing else: inference is deterministic).
        voxel_size: voxel edge of the first pyramid level; level s has ``voxel_size * 2**(s-1)``.
        num_stages: pyramid levels = KPConv encoder stages; the last one gives the patches.
        max_points: point budget per cloud after the first voxelisation; a larger cloud is subsampled by a
            uniform stride over its voxels (sorted by voxel key), a deterministic rule.
        max_neighbors: neighbours per KPConv / pooling neighbourhood (the nearest within the radius).
        kpconv_radius: KPConv neighbourhood radius in voxels of its level.
        kpconv_sigma: KPConv kernel-point influence distance in voxels of its level.
        kernel_points: kernel points per KPConv.
        init_dim: width of the first KPConv; stage s outputs ``init_dim * 2**s`` channels.
        fine_stage: pyramid level of the point-level features (level 2 in the released code).
        fine_dim: width d' of the point-level features.
        patch_dim: width d of the patch-level features and of their position embeddings.
        window_voxel: voxel edge that groups patch centres into windows.
        window_width: DGCNN width unit of the window module (DCP's 64, 64, 128, 256 -> 512 are 1, 1, 2, 4, 8 units).
        window_k: neighbours of the DGCNN graph on the window centres.
        window_heads: heads of the DCP-style window transformer.
        beltrami: run the Beltrami neural diffusion (off: features and positions go to the transformer as they are).
        graph_learner: the diffusion's f_BND: ``edgeconv`` (paper), ``gat``, ``attnknn`` or ``pointpn``.
        rewiring: ``position``: the graph is rebuilt on the position half, seeded with the coordinates (paper);
            ``feature``: the original Beltrami rewiring, whose positional half is learnt from the features.
        knn_k: neighbours k of the diffusion graph.
        edge_hidden: hidden width of the graph learner (the paper's EdgeConv [2*2d, h] and [2h + 2d, 2d]).
        position_scale: alpha of the paper: the positional half starts as alpha * coordinates.
        beltrami_time: T_f, the diffusion's integration horizon [0, T_f].
        transformer_ode: integrate the transformer as a neural ODE (off: ``transformer_layers`` discrete layers).
        transformer_time: the transformer ODE's horizon [0, T].
        heads: attention heads of the feature-position transformer.
        transformer_hidden: total attention width (heads x per-head width).
        ffn_hidden: hidden width of the transformer's feed-forward networks.
        transformer_layers: layers of the discrete transformer (only when ``transformer_ode`` is off).
        ode_method: a torchdiffeq solver (``dopri5``, ``euler``, ``rk4``, ...), for both ODEs.
        ode_step: step of fixed-step solvers.
        ode_rtol: relative tolerance of adaptive solvers.
        ode_atol: absolute tolerance of adaptive solvers.
        ode_max_steps: an adaptive solver gives up (the pair fails) past this many steps.
        use_windows: restrict patch matching to matched windows.
        window_topk: window correspondences kept by the Top-K.
        window_outlier_radius: radius of the radius outlier removal of matched windows.
        window_outlier_min_neighbors: a matched window needs this many other matched windows within the radius.
        patch_topk: N_p, patch correspondences kept by the Top-K.
        patch_radius: Gamma: a patch holds the fine points within this distance of its centre.
        patch_points: at most this many points per patch (the nearest to the centre).
        sinkhorn_iters: Sinkhorn iterations of the point matching.
        sinkhorn_temperature: cosine similarities are divided by this before the Sinkhorn.
        point_topk: a point pair must be within the top-k of its row and of its column.
        point_threshold: and have a matching probability above this.
        lgr_acceptance_radius: inlier radius of local-to-global registration.
        lgr_refine_steps: global refinement steps of local-to-global registration.
        lgr_min_correspondences: a patch pair needs this many correspondences for its local transform.
        circle_pos_margin: circle-loss positive margin (and optimum).
        circle_neg_margin: circle-loss negative margin (and optimum).
        circle_log_scale: circle-loss scale.
        circle_pos_overlap: patch pairs overlapping more than this are positives (those not overlapping: negatives).
        window_loss: add the circle loss on windows (a third learnable-weighted term; see docs/posdiffnet.md).
        overlap_radius: a point counts as overlapping when the other cloud has a point this close (ground truth).
        point_pos_radius: ground-truth point correspondences of the NLL loss are closer than this.
        train_patch_pairs: patch pairs (largest ground-truth overlap first) whose points enter the NLL loss.
        position_origin: ``sensor``: positions in the sensor frame, as given; ``centroid``: each cloud's positions
            relative to its own centroid (translation-equivariant end to end).
        knn_self: the diffusion's kNN graph counts the node itself among its k (off: k other nodes, as released).
        diffusion_width: ``patch``: the patch diffusion runs on the coarse features projected to d (state 2d);
            ``backbone``: on the backbone's coarse features as they are (released: 2048, a 4096-wide state), the
            projection to d comes after the transformer.
        transformer_width: residual width of the transformer between an input and an output projection (released:
            128); 0: no projections, the transformer runs at the width of its input.
        position_norm: layer-normalise the position embedding E before the attention (off: E as it is, released).
        position_dynamics: the transformer ODE's dE/dt: ``ffn`` = f_fc(E) (the paper's FC network) or
            ``identity``: dE/dt = E (released: the ODE function returns its position input as the derivative).
        position_embedding: what the transformer's position term sees: ``beltrami``: E from the diffusion (the
            paper); ``coordinates``: the undiffused coordinate embedding ("w/o Beltrami embedding");
            ``geometric``: GeoTransformer's geometric structure embedding of pairwise distances and angles
            ("w/ geometric (positional) embedding").
        transformer_kind: ``fp``: the feature-position transformer; ``geometric``: GeoTransformer's geometric
            self-attention + cross-attention in its place ("w/ geometric transformer", ``transformer_layers``
            self / cross pairs); ``none``: no transformer ("w/o diffusion-based Transformer").
        train_patch_sampling: training patch pairs of the NLL: ``top``: the ``train_patch_pairs`` largest overlaps;
            ``random``: that many drawn at random among those overlapping > ``circle_pos_overlap`` (released).
        loss_balance: ``learned`` exp(-w) L + w weights (the paper's text) or ``fixed`` at w = 0 (released: a plain
            sum).
    """

    preset: Preset = "mini"
    device: str = "cpu"
    checkpoint: str = ""
    seed: int = 0
    voxel_size: float | None = None
    num_stages: int | None = None
    max_points: int | None = None
    max_neighbors: int | None = None
    kpconv_radius: float | None = None
    kpconv_sigma: float | None = None
    kernel_points: int | None = None
    init_dim: int | None = None
    fine_stage: int | None = None
    fine_dim: int | None = None
    patch_dim: int | None = None
    window_voxel: float | None = None
    window_width: int | None = None
    window_k: int | None = None
    window_heads: int | None = None
    beltrami: bool | None = None
    graph_learner: Literal["edgeconv", "dgcnn", "gat", "attnknn", "pointpn"] | None = None
    rewiring: Literal["position", "feature"] | None = None
    knn_k: int | None = None
    edge_hidden: int | None = None
    position_scale: float | None = None
    beltrami_time: float | None = None
    transformer_ode: bool | None = None
    transformer_time: float | None = None
    heads: int | None = None
    transformer_hidden: int | None = None
    ffn_hidden: int | None = None
    transformer_layers: int | None = None
    ode_method: str | None = None
    ode_step: float | None = None
    ode_rtol: float | None = None
    ode_atol: float | None = None
    ode_max_steps: int | None = None
    use_windows: bool | None = None
    window_topk: int | None = None
    window_outlier_radius: float | None = None
    window_outlier_min_neighbors: int | None = None
    patch_topk: int | None = None
    patch_radius: float | None = None
    patch_points: int | None = None
    sinkhorn_iters: int | None = None
    sinkhorn_temperature: float | None = None
    point_topk: int | None = None
    point_threshold: float | None = None
    lgr_acceptance_radius: float | None = None
    lgr_refine_steps: int | None = None
    lgr_min_correspondences: int | None = None
    circle_pos_margin: float | None = None
    circle_neg_margin: float | None = None
    circle_log_scale: float | None = None
    circle_pos_overlap: float | None = None
    window_loss: bool | None = None
    overlap_radius: float | None = None
    point_pos_radius: float | None = None
    train_patch_pairs: int | None = None
    position_origin: Literal["sensor", "centroid"] | None = None
    knn_self: bool | None = None
    diffusion_width: Literal["patch", "backbone"] | None = None
    transformer_width: int | None = None
    position_norm: bool | None = None
    position_dynamics: Literal["ffn", "identity"] | None = None
    position_embedding: Literal["beltrami", "coordinates", "geometric"] | None = None
    transformer_kind: Literal["fp", "geometric", "none"] | None = None
    train_patch_sampling: Literal["top", "random"] | None = None
    loss_balance: Literal["learned", "fixed"] | None = None

    ablation: ClassVar[str] = "full"

    def __post_init__(self) -> None:
        unset = [f.name for f in dataclasses.fields(self) if getattr(self, f.name) is None]
        if unset:  # a preset itself is built with every field given, so it needs no PRESETS yet
            if self.preset not in PRESETS:
                raise ConfigError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
            base, changes = PRESETS[self.preset], ABLATIONS[self.ablation]
            for name in unset:
                object.__setattr__(self, name, changes[name] if name in changes else getattr(base, name))
        self._validate()

    def _validate(self) -> None:
        check_positive(
            self, "voxel_size", "num_stages", "max_points", "max_neighbors", "kpconv_radius", "kpconv_sigma",
            "kernel_points", "init_dim", "fine_dim", "patch_dim", "window_voxel", "window_width", "window_k",
            "window_heads", "knn_k", "edge_hidden", "position_scale", "beltrami_time", "transformer_time", "heads",
            "transformer_hidden", "ffn_hidden", "transformer_layers", "ode_step", "ode_rtol", "ode_atol",
            "ode_max_steps", "window_topk", "window_outlier_radius", "patch_topk", "patch_radius", "patch_points",
            "sinkhorn_iters", "sinkhorn_temperature", "point_topk", "lgr_acceptance_radius",
            "lgr_min_correspondences", "circle_log_scale", "overlap_radius", "point_pos_radius", "train_patch_pairs",
        )
        check_non_negative(self, "seed", "lgr_refine_steps", "window_outlier_min_neighbors", "circle_pos_margin")
        check_fraction(self, "circle_pos_overlap")
        if not 0 <= self.point_threshold < 1:
            raise ConfigError(f"point_threshold must be in [0, 1), got {self.point_threshold}")
        if not 1 <= self.fine_stage < self.num_stages:
            raise ConfigError(f"fine_stage must be in [1, num_stages), got {self.fine_stage} with "
                              f"num_stages={self.num_stages}")
        if self.patch_dim < 3:
            raise ConfigError("patch_dim must be >= 3: the positional half starts with the three coordinates")
        if self.fine_dim < 3:
            raise ConfigError("fine_dim must be >= 3: the positional half starts with the three coordinates")
        for name, width, heads in (("transformer_hidden", self.transformer_hidden, self.heads),
                                   ("8 * window_width", 8 * self.window_width, self.window_heads),
                                   ("edge_hidden", self.edge_hidden, 4)):  # GAT / attention learners: 4 heads
            if width % heads:
                raise ConfigError(f"{name} ({width}) must be divisible by the number of heads ({heads})")
        if self.ode_method not in ADAPTIVE_SOLVERS + FIXED_SOLVERS:
            raise ConfigError(f"ode_method must be one of {', '.join(ADAPTIVE_SOLVERS + FIXED_SOLVERS)}, "
                              f"got {self.ode_method!r}")
        if self.lgr_min_correspondences < 3:
            raise ConfigError("lgr_min_correspondences must be >= 3 (a rigid fit needs 3 points)")
        if self.circle_neg_margin <= self.circle_pos_margin:
            raise ConfigError("circle_neg_margin must be larger than circle_pos_margin")
        if not (self.device == "cpu" or self.device == "cuda" or self.device.startswith("cuda:")):
            raise ConfigError(f"device must be cpu, cuda or cuda:N, got {self.device!r}")

    def arch(self) -> dict[str, Any]:
        """The fields a checkpoint must agree on (see :data:`ARCH_FIELDS`)."""
        return {name: getattr(self, name) for name in ARCH_FIELDS}


# The presets: complete configurations; a run's unset fields come from the one it names (then its ablation).
PAPER = PosDiffNetConfig(
    preset="paper",
    # what the paper states: d = 256 (the state 2d = 512), k = 15, EdgeConv [1024, 512] and [1536, 512] (the
    # released f_BND with width 512: see graph_learners.DGCNNLearner), four heads of 128, dopri5 with
    # rtol = atol = 0.01 over [0, 1] and [0, 2], 1024 points per cloud, windows
    voxel_size=0.3, num_stages=5, max_points=1024, max_neighbors=36, kpconv_radius=4.25, kpconv_sigma=2.0,
    kernel_points=15, init_dim=64, fine_stage=2, fine_dim=256, patch_dim=256,
    window_voxel=9.6, window_width=64, window_k=20, window_heads=4, use_windows=True,
    beltrami=True, graph_learner="dgcnn", rewiring="position", knn_k=15, knn_self=False, edge_hidden=512,
    position_scale=1.0, beltrami_time=1.0,
    transformer_ode=True, transformer_time=2.0, heads=4, transformer_hidden=512, ffn_hidden=512, transformer_layers=2,
    ode_method="dopri5", ode_step=0.25, ode_rtol=0.01, ode_atol=0.01, ode_max_steps=64,
    window_topk=64, window_outlier_radius=24.0, window_outlier_min_neighbors=1,
    # what it leaves open: the released code's values
    patch_topk=786, patch_radius=7.2, patch_points=20, sinkhorn_iters=100, sinkhorn_temperature=0.1,
    point_topk=1, point_threshold=0.05, lgr_acceptance_radius=3.0, lgr_refine_steps=5, lgr_min_correspondences=3,
    circle_pos_margin=0.1, circle_neg_margin=1.4, circle_log_scale=24.0, circle_pos_overlap=0.1,
    overlap_radius=0.1, point_pos_radius=0.1, train_patch_pairs=128, train_patch_sampling="random",
    # our choices (docs/posdiffnet.md, "Faithfulness, point by point"), which `reference` reverts
    window_loss=True, position_origin="sensor", diffusion_width="patch", transformer_width=0, position_norm=True,
    position_dynamics="ffn", position_embedding="beltrami", transformer_kind="fp", loss_balance="learned",
)

# The released network as released: no window module; f_BND = one EdgeConv hop + BN + ReLU on the kNN of 15 other
# nodes; the patch diffusion on the 2048-d backbone features (a 4096-wide state); the transformer at width 128
# between input / output projections, no normalisation of the position embedding and dE/dt = E; Euler with step
# 1; mutual top-1 point pairs; ground-truth radii 0.1 m; 128 random training patch pairs; fixed loss weights.
REFERENCE = dataclasses.replace(
    PAPER, preset="reference", use_windows=False, window_loss=False, ode_method="euler", ode_step=1.0,
    transformer_hidden=128, ffn_hidden=256, diffusion_width="backbone", transformer_width=128, position_norm=False,
    position_dynamics="identity", loss_balance="fixed",
)

# Small enough to train on two CPU cores; the default and what ships with weights. Our variant of the network
# (two-hop EdgeConv, kNN with the node itself, top-3 point pairs, 0.6 / 1.0 m ground-truth radii): its weights
# were trained with exactly these values.
MINI = dataclasses.replace(
    PAPER, preset="mini", voxel_size=0.5, num_stages=4, max_points=4096, max_neighbors=20, init_dim=16, fine_dim=32,
    patch_dim=64, window_voxel=12.0, window_width=16, knn_k=10, knn_self=True, graph_learner="edgeconv",
    edge_hidden=64, position_scale=0.1, ode_method="euler", ode_step=0.5, transformer_hidden=64, ffn_hidden=128,
    window_topk=32, window_outlier_radius=30.0, patch_topk=128, patch_radius=6.0, patch_points=16, sinkhorn_iters=20,
    point_topk=3, lgr_acceptance_radius=2.0, overlap_radius=1.0, point_pos_radius=0.6, train_patch_pairs=64,
    train_patch_sampling="top",
)

PRESETS: dict[str, PosDiffNetConfig] = {"paper": PAPER, "reference": REFERENCE, "mini": MINI}


def variant_name(key: str) -> str:
    """The registry name of a variant: ``posdiffnet`` for the full model, ``posdiffnet-KEY`` for an ablation."""
    return "posdiffnet" if key == "full" else f"posdiffnet-{key}"
