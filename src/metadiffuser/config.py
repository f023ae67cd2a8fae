"""Typed, frozen configuration of every stage: the schema, and what the schema knows of itself.

The named presets (`quick`, `cpu`, `paper`) are data in `metadiffuser.presets`
(`make_config(env, preset)`); the CLI lets any field be overridden on top (`--planner.lam 0.5`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

from metadiffuser.config_compat import AGENT_ENCODERS, AGENT_ONLY_SECTIONS, EVAL_ADDED_FIELDS, LATE_FIELDS, context_identity, diffusion_identity, without_neutral

PRESETS = ("quick", "cpu", "paper")  # their values: metadiffuser.presets


# Top-level fields that may change between invocations of one run (they never change results'
# identity: a run directory's config guard and the experiment runner's eval-only arms ignore them).
RUNTIME_KEYS = ("seeds", "threads", "workers", "device", "save_every", "snapshot_every")

@dataclass(frozen=True)
class DataConfig:
    episodes_per_task: int = 50  # expert training episodes per train task
    warm_start_episodes: int = 5  # episodes per test task and quality (only used to infer z)
    expert_noise: float = 0.0  # std of Gaussian noise on the expert's training-data actions
    expert_random_prob: float = 0.0  # chance per step that the expert's training data takes a uniform action
    experts_dir: str = ""  # MuJoCo families: folder of <env>/{expert,medium}.safetensors ("": the shipped ones)
    # Meta-World: train on this many goals instead of ML1's 50 (0: ML1's own). Each ML1 goal fixes the
    # object's start too, so more goals are the only way to show the planner more starts.
    train_tasks: int = 0
    medium_target: float = 0.5  # medium return sits this far from random to expert
    seed: int = 12345  # collection seed (independent of the training seed)


@dataclass(frozen=True)
class ContextConfig:
    # learned: the paper's E (eq. 1); gt: the task's true parameters as z (Ours+GT); corro: a
    # CORRO-style contrastive encoder (Ours+CORRO); focal: FOCAL's distance-metric encoder of single
    # transitions; with corro / focal, R and P then fit on its z
    encoder: Literal["learned", "gt", "corro", "focal"] = "learned"
    h: int = 4  # transitions per context window
    z_dim: int = 64
    enc_hidden: int = 128
    model_hidden: int = 128
    # training-task data the context model learns from; the paper's Table 8 "mixed" setting, which
    # also makes z robust to medium / random warm-start data at meta-test time
    train_qualities: tuple[str, ...] = ("expert", "medium", "random")
    max_windows: int = 32  # windows aggregated into one z during pretraining (1..max drawn per batch)
    targets_per_task: int = 16  # transitions each z must explain
    batch_tasks: int = 64
    steps: int = 8000
    lr: float = 1e-3  # the paper's 2e-4 is for its 1000 epochs; the cpu budget needs faster steps
    corro_negatives: int = 16  # encoder = corro: relabelled negatives per anchor
    corro_temperature: float = 0.1
    # encoder = corro: what gives the negatives their (r, s'): task-model, M(s, a, task) over the training
    # tasks; cvae, CORRO's own default, a conditional VAE of (r, s') given (s, a) over the pooled data of
    # all tasks, sampled from its prior (one latent per set). Either learns beside the encoder.
    corro_relabel: Literal["task-model", "cvae"] = "task-model"
    # real: anchor and positive are the task's recorded transitions (CORRO); pooled (the default): another
    # task's (s, a) relabelled under the task (task-model only), so the reward's level cannot tell them
    # apart. With real anchors each task's own expert earns the high rewards and the encoder learns
    # "the high reward is the real one" instead of the task (docs/results/baselines.md#corro).
    corro_anchor: Literal["real", "pooled"] = "pooled"
    corro_set_size: int = 1  # transitions per anchor / positive / negative, embeddings averaged (CORRO: 1)
    # encoder = corro: whose (s, a) the negatives relabel. anchor (CORRO): the encoder can rank them by
    # (s, a) alone, and on dynamics-varying families it maps every transition to one point instead;
    # positive (the default): every candidate shares the positive's (s, a), so only (r, s') tells them
    # apart (the probe: Point-Robot 0.134 -> 0.016, FOCAL 0.011; docs/results/baselines.md#corro)
    corro_negatives_of: Literal["anchor", "positive"] = "positive"
    # the return model J(x, z) the dual guide climbs and candidates are ranked by: mlp, sum_t R(s_t, a_t, z)
    # (R as trained in eq. 1); unet, the appendix's U-Net down-sampling half over the whole plan window,
    # fit to window returns on the z bank (trained with the plan generator, stored in its checkpoint)
    reward_arch: Literal["mlp", "unet"] = "mlp"
    # encoder = focal (and the FOCAL agent): the distance metric loss beta / (||z_i - z_j||^power + eps)
    focal_beta: float = 1.0
    focal_power: float = 2.0  # the power of the distance in FOCAL's loss for different tasks
    focal_eps: float = 0.1  # the epsilon in its denominator
    # observation dimensions the encoder E does not see (zeroed in s and s' of its windows; R and P still
    # see them): a task-varying observation that does not define the task, e.g. Meta-World reach's
    # resting puck (4 5 6 22 23 24), otherwise lets E name training tasks by it (docs/results/metaworld.md)
    hidden_obs: tuple[int, ...] = ()


@dataclass(frozen=True)
class DiffusionConfig:
    horizon: int = 4  # H
    n_steps: int = 20  # K
    schedule: Literal["cosine", "linear"] = "cosine"
    predict_epsilon: bool = False
    beta: float = 0.3  # context dropout (beta = 1: unconditional, the paper's UDiffuser)
    dim: int = 32
    dim_mults: tuple[int, ...] = (1, 2)
    # the noise model: the temporal U-Net (Diffuser's and the paper's; dim and dim_mults), or a transformer
    # over the plan's time steps (DiT-style blocks, adaptive layer norm on the step and context; tf_* below)
    network: Literal["unet", "transformer"] = "unet"
    tf_width: int = 128  # the transformer's token width
    tf_depth: int = 4  # the transformer's number of blocks
    tf_heads: int = 4  # the transformer's attention heads (they divide tf_width)
    action_weight: float = 10.0  # loss weight of the first action (the one executed)
    batch_size: int = 128
    steps: int = 12000
    lr: float = 1e-3
    # the learning rate over the run: constant, or a linear warm-up over `warmup_steps` then a cosine
    # decay to `lr_final` x lr at the last step (short runs end on small steps instead of mid-noise)
    lr_schedule: Literal["constant", "cosine"] = "constant"
    warmup_steps: int = 0  # steps of linear warm-up (cosine schedule)
    lr_final: float = 0.1  # the cosine schedule's last learning rate, as a fraction of lr
    # weight of each diffusion step k in the loss: uniform (Diffuser's), or min-SNR-gamma (Hang et al.
    # 2023: min(SNR_k, gamma), so the near-clean steps stop dominating), normalised to at most 1
    loss_weighting: Literal["uniform", "min_snr"] = "uniform"
    snr_gamma: float = 5.0  # gamma of min-SNR-gamma (with loss_weighting min_snr only)
    ema_decay: float = 0.995  # the planner plans with an EMA of the trained weights, of this decay
    ema_every: int = 10  # steps between EMA updates
    ema_start: int = 500  # until this step the EMA copies the weights instead of averaging them
    z_bank: int = 64  # contexts per train task, each from a random set of windows, to condition on
    z_windows: int = 8  # windows per bank context
    # the plan generator: the conditional diffusion model, or the paper's CVAE-Planner baseline
    # (same windows, z bank, batch, steps and lr; the fields below apply to it only)
    generator: Literal["diffusion", "cvae"] = "diffusion"
    cvae_latent: int = 16  # CVAE-Planner's latent size
    cvae_hidden: int = 256  # CVAE-Planner's hidden width
    cvae_kl_weight: float = 0.1  # CVAE-Planner's KL weight


@dataclass(frozen=True)
class PlannerConfig:
    solver: Literal["ddpm", "ddim", "dpm++2m"] = "ddpm"
    sample_steps: int | None = None  # DDIM / DPM-Solver++ steps (None: all K)
    eta: float = 0.0  # DDIM stochasticity (0: deterministic, 1: DDPM-like)
    replan_from: float = 0.0  # warm start: re-noise the previous plan to this fraction of K and denoise from there (0: off)
    omega: float = 1.2  # classifier-free guidance weight
    guide_scale: float = 1.0  # scale of the dual guide (0: no classifier guidance)
    lam: float = 0.5  # lambda, weight of the dynamics guide relative to the reward guide
    t_stopgrad: int = 2
    guide_on: Literal["x0", "xk"] = "x0"
    guide_space: Literal["eps", "x0"] = "eps"  # eps: paper eq. 8; x0: shift the x0 estimate directly
    n_candidates: int = 4  # plans per step; the one with the highest predicted return is executed
    # which first action is executed: the best-scored candidate's (the paper's rule), or the mean of every
    # candidate's first action, which averages out the behaviour data's action noise that the generator
    # reproduces (bench/planner/action_noise.py); for unimodal action choices only: a mean blurs modes
    execute: Literal["best", "mean"] = "best"
    temperature: float = 1.0  # scale of each step's sampling noise (DDPM, DDIM eta > 0); not of the starting noise, so no effect with DDIM eta = 0 or DPM-Solver++
    clip_denoised: float | None = 5.0
    # DPM-Solver++(2M) only: the last step at first order below 15 steps, as the reference implementation
    # does; off, since on trained models it moved plans further from the ODE's (bench/planner/solver_error.py)
    lower_order_final: bool = False


@dataclass(frozen=True)
class EvalConfig:
    warm_starts: tuple[str, ...] = ("expert", "medium", "random")
    episodes_per_task: int = 3
    context_windows: int = 32  # windows of warm-start data aggregated into a test task's z
    # evaluate the plan generator as it was after this many training steps (a snapshot that a run
    # with `snapshot_every` kept); 0: the finished one
    snapshot: int = 0
    # which of a snapshot's weights plan: the EMA's (what the finished checkpoint keeps), or the raw
    # optimiser iterate beside it (snapshots keep both), to see what the average buys a short run
    weights: Literal["ema", "raw"] = "ema"


@dataclass(frozen=True)
class PromptDTConfig:
    """The Prompt-DT baseline (agent = "prompt-dt"). The defaults are the cpu preset: the
    original's depth, heads, context and prompt at half its width (128), ~0.07 s a step on one
    core; the `paper` preset restores the original's width, batch, steps and lr."""

    embed_dim: int = 64
    n_layer: int = 3
    n_head: int = 1
    context: int = 20  # K: steps of history the transformer sees
    prompt_len: int = 5  # steps of the task's stored trajectory prepended as the prompt
    dropout: float = 0.1
    batch_size: int = 16
    steps: int = 5000
    lr: float = 3e-4  # the original's 1e-4 is for 20x the steps
    warmup_steps: int = 500
    weight_decay: float = 1e-4


@dataclass(frozen=True)
class TDConfig:
    """The TD-learning baselines (agent = focal / corro): BRAC with value penalty on a context-
    conditioned policy and twin critics, over z from a task encoder trained apart (FOCAL's DML or
    CORRO's InfoNCE, `context.*`). The defaults are the cpu preset; `paper` takes FOCAL-ICLR's."""

    train_qualities: tuple[str, ...] = ("expert",)  # training-task data the agent learns from (the paper's: expert)
    hidden: int = 256
    layers: int = 2
    batch_size: int = 256
    behavior_steps: int = 4000  # maximum-likelihood fit of the behaviour policy, before the TD steps
    behavior_nll_beta: float = 0.5  # beta-NLL weighting of that fit (0: plain NLL)
    steps: int = 20000  # actor-critic steps
    lr: float = 3e-4
    discount: float = 0.99
    tau: float = 0.005  # target critics' soft update
    alpha: float = 1.0  # weight of the divergence penalty (its start value when alpha_lr > 0)
    alpha_lr: float = 0.0  # FOCAL's dual update of alpha towards target_divergence (0: alpha fixed)
    target_divergence: float = 0.05
    alpha_max: float = 2000.0
    reward_scale: float = 1.0
    z_bank: int = 64  # contexts per training task the agent is conditioned on
    z_windows: int = 8  # windows per bank context
    # standardise z per dimension (mean and std over the training tasks' z bank) before BRAC's networks
    # read it, so an encoder whose z spread is small beside the normalised states (CORRO's unit vectors)
    # is read at the scale of one whose spread is large (FOCAL's); the statistics go in the checkpoint.
    # On: CORRO +212 on Cheetah-Dir, +112 on Ant-Dir (seed 0), FOCAL -22 / +5 (docs/results/baselines.md)
    z_norm: bool = True


@dataclass(frozen=True)
class Config:
    env: str = "point-robot"
    preset: str = "cpu"
    # planner: MetaDiffuser and its ablations / generators; prompt-dt: the Prompt-DT baseline;
    # focal / corro: the TD-learning baselines (BRAC on FOCAL's or CORRO's task encoder)
    agent: Literal["planner", "prompt-dt", "focal", "corro"] = "planner"
    seeds: tuple[int, ...] = (0,)  # each seed trains and evaluates its own models on the shared data
    device: str = "cpu"  # "cpu", "cuda", "cuda:1", ... or "auto"
    threads: int = 0  # torch CPU threads (0: torch's default)
    workers: int = 1  # processes that collect datasets side by side (the data do not depend on it)
    save_every: int = 1000  # training steps between resumable checkpoints of a stage in progress
    # keep the plan generator every this many training steps (seed_<s>/snapshots/), so return against
    # training steps can be measured afterwards (`--eval.snapshot`); 0: off. Snapshots change nothing trained.
    snapshot_every: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    context: ContextConfig = field(default_factory=ContextConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    prompt_dt: PromptDTConfig = field(default_factory=PromptDTConfig)
    td: TDConfig = field(default_factory=TDConfig)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def section(self, name: str) -> dict:
        """One section as a dict, without late-added fields that sit at their neutral value (and the
        fields of the encoders, for the context, or noise models, for the diffusion, it does not use)."""
        d = dataclasses.asdict(getattr(self, name))
        identity = {"context": context_identity, "diffusion": diffusion_identity}.get(name)
        return identity(d) if identity else without_neutral(d, LATE_FIELDS.get(name, {}))

    def identity(self) -> dict:
        """What the run is, as two configs are compared (a run directory's guard, eval-only checks):
        each section as its hashes see it (`section`), the other settings as they are, the runtime
        keys and the sections its agent never reads (`AGENT_ONLY_SECTIONS`) left out. So a field that does
        not act on this run (another encoder's, another agent's, or one at its neutral value) never makes
        an old run differ from today's config. A TD agent (focal, corro)
        trains the encoder it is named for, whatever `context.encoder` says, so that encoder's fields count."""
        sections, cfg = config_sections(), self
        if self.agent in AGENT_ENCODERS:
            cfg = dataclasses.replace(self, context=dataclasses.replace(self.context, encoder=typing.cast(Any, AGENT_ENCODERS[self.agent])))
        unread = {name for name, agents in AGENT_ONLY_SECTIONS.items() if self.agent not in agents}
        return {k: (cfg.section(k) if k in sections else v) for k, v in cfg.to_json().items() if k not in RUNTIME_KEYS and k not in unread}

    def section_hash(self, *names: str) -> str:
        """Hash of the named sections plus the env: a checkpoint records what it was trained with."""
        blob = json.dumps({"env": self.env, **{n: self.section(n) for n in names}}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def identity_diff(stored: Config, cfg: Config) -> list[str]:
    """The keys of `cfg.identity()` in which it differs from `stored`: what the run guards and the
    eval-only check compare (an empty list: the same run)."""
    a, b = stored.identity(), cfg.identity()
    return [k for k in b if a.get(k) != b[k]]


def config_sections() -> dict[str, type]:
    """Config's sections, read off its fields: those whose type is itself a dataclass (a new
    section is one new field of Config, listed nowhere else)."""
    hints = typing.get_type_hints(Config)
    return {f.name: hints[f.name] for f in dataclasses.fields(Config) if dataclasses.is_dataclass(hints[f.name])}


def config_from_json(d: dict) -> Config:
    """Rebuild a Config from `config.json`, rejecting unknown keys with their names. A field the
    file lacks was added after it was written, so it takes its neutral value (the code as it was
    then; config_compat), not today's default: a CORRO run from before pooled anchors became the
    default reads back as the recorded-anchor run it was, and its checkpoints still match."""
    sub = config_sections()

    def build(cls: type, data: dict, section: str = "") -> Any:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields)
        if unknown:
            raise ValueError(f"unknown config key(s) for {cls.__name__}: {', '.join(sorted(unknown))}")
        neutral = {**LATE_FIELDS.get(section, {}), **EVAL_ADDED_FIELDS.get(section, {})}
        kw: dict[str, Any] = {k: v for k, v in neutral.items() if k in fields and k not in data}
        for name, value in data.items():
            if cls is Config and name in sub:
                kw[name] = build(sub[name], value, name)
            elif isinstance(value, list):
                kw[name] = tuple(value)
            else:
                kw[name] = value
        return cls(**kw)

    return build(Config, d)


def with_overrides(cfg: Config, overrides: dict) -> Config:
    """`cfg` with dotted-key overrides applied, e.g. {"planner.lam": 0.5, "seeds": (0, 1)};
    an unknown key is an error that names it."""
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if not name:
            if section not in {f.name for f in dataclasses.fields(cfg)}:
                raise ValueError(f"unknown config key {key!r}")
            cfg = dataclasses.replace(cfg, **{section: value})
            continue
        sub: Any = getattr(cfg, section, None)
        if sub is None or not dataclasses.is_dataclass(sub) or isinstance(sub, type) or name not in {f.name for f in dataclasses.fields(sub)}:
            raise ValueError(f"unknown config key {key!r}")
        changed: Any = dataclasses.replace(sub, **{name: value})
        cfg = dataclasses.replace(cfg, **{section: changed})
    return cfg
