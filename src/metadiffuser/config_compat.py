"""How configs and results written before a field existed still match: each added field's neutral
value (the one that reproduces the code before it), left out of hashes and stored identities.

A field added to a training section goes in LATE_FIELDS (checkpoint hashes leave it out at its
neutral value, so older checkpoints stay valid); a planner or eval field in EVAL_ADDED_FIELDS
(cached evaluations and published results stay valid).
"""

from __future__ import annotations

# Fields added after runs already existed, with the value that means "as before": at that value
# they are left out of checkpoint hashes and stored settings, so older runs stay valid.
LATE_FIELDS: dict[str, dict] = {
    "data": {"experts_dir": "", "train_tasks": 0},
    "context": {
        "encoder": "learned", "corro_negatives": 16, "corro_temperature": 0.1, "focal_beta": 1.0, "focal_power": 2.0, "focal_eps": 0.1,
        "reward_arch": "mlp", "hidden_obs": (), "corro_relabel": "task-model", "corro_anchor": "real", "corro_set_size": 1,
        "corro_negatives_of": "anchor",
    },
    "diffusion": {
        "generator": "diffusion", "cvae_latent": 16, "cvae_hidden": 256, "cvae_kl_weight": 0.1,
        "lr_schedule": "constant", "warmup_steps": 0, "lr_final": 0.1, "loss_weighting": "uniform", "snr_gamma": 5.0,
        "network": "unet", "tf_width": 128, "tf_depth": 4, "tf_heads": 4,
    },
    "td": {"z_norm": False},  # the TD runs before z standardisation
}

# Planner and eval fields added after evaluations were cached, with the value that reproduces the code
# before them: evaluation keys leave them out at that value, so adding a field never invalidates old results.
EVAL_ADDED_FIELDS: dict[str, dict[str, object]] = {"planner": {"lower_order_final": False, "execute": "best"}, "eval": {"weights": "ema"}}

# Fields (by section) added after config hashes were published (each table's provenance line, the per-seed
# records that `--carry` matches on): config_hash leaves each out at its neutral value above, so adding a
# field never changes a published hash.
HASH_ADDED_FIELDS: dict[str, tuple[str, ...]] = {"planner": ("execute",)}


def hash_identity(section: str, d: dict) -> dict:
    """A config section (as a dict) as config_hash sees it: without the HASH_ADDED_FIELDS at their neutral value."""
    neutral = {**LATE_FIELDS.get(section, {}), **EVAL_ADDED_FIELDS.get(section, {})}
    return without_neutral(d, {k: neutral[k] for k in HASH_ADDED_FIELDS.get(section, ())})


# Context fields that only one encoder reads (by name prefix): a run on another encoder leaves them out
# of its hash, so their defaults can change (CORRO's anchors) without retraining every other run.
ENCODER_FIELDS: dict[str, str] = {"corro": "corro_", "focal": "focal_"}
# Sections that only some agents read: a run of another agent leaves them out of its identity, so a
# change to the TD baselines' defaults (or Prompt-DT's) never makes a planner run differ from today's config.
AGENT_ONLY_SECTIONS: dict[str, tuple[str, ...]] = {"td": ("focal", "corro"), "prompt_dt": ("prompt-dt",)}
# The TD agents (methods.td_agent) and the encoder each trains whatever context.encoder says: a run of
# one is compared and hashed with that encoder's fields.
AGENT_ENCODERS: dict[str, str] = {"focal": "focal", "corro": "corro"}


def context_identity(context: dict) -> dict:
    """A context section (as a dict) as checkpoint hashes see it: the late fields at their neutral
    value and the other encoders' own fields left out."""
    return without_neutral(without_others(context, context.get("encoder"), ENCODER_FIELDS), LATE_FIELDS["context"])


# Diffusion fields that only one noise model reads (by name prefix): a run on another network leaves them
# out of its hash, so a preset can change the transformer's size without retraining every U-Net run.
NETWORK_FIELDS: dict[str, str] = {"transformer": "tf_"}


def diffusion_fields(diffusion: dict) -> dict:
    """A diffusion section (as a dict) without the fields of the noise models it does not build."""
    return without_others(diffusion, diffusion.get("network", "unet"), NETWORK_FIELDS)


def without_others(d: dict, chosen: object, own_fields: dict[str, str]) -> dict:
    """`d` without the fields (by name prefix, `own_fields[component]`) of every component but `chosen`:
    the encoders of a context section, the noise models of a diffusion section."""
    others = tuple(prefix for name, prefix in own_fields.items() if name != chosen)
    return {k: v for k, v in d.items() if not k.startswith(others)}


def diffusion_identity(diffusion: dict) -> dict:
    """A diffusion section (as a dict) as checkpoint hashes see it: the late fields at their neutral
    value and the other noise models' own fields left out."""
    return without_neutral(diffusion_fields(diffusion), LATE_FIELDS["diffusion"])


def without_neutral(d: dict, neutral: dict) -> dict:
    """`d` without the fields that sit at their neutral value (LATE_FIELDS, EVAL_ADDED_FIELDS)."""
    return {k: v for k, v in d.items() if not (k in neutral and v == neutral[k])}


def planner_identity(planner: dict) -> dict:
    """A planner section (as JSON) as evaluation keys hash it and stored results are matched on."""
    return without_neutral(planner, EVAL_ADDED_FIELDS["planner"])


def eval_identity(eval_section: dict) -> dict:
    """An eval section (as JSON) as evaluation keys hash it, without the warm starts (each is keyed on its own)."""
    return without_neutral({k: v for k, v in eval_section.items() if k != "warm_starts"}, EVAL_ADDED_FIELDS["eval"])
