"""One definition per experiment of the paper: the arms (table columns) and their configs.

An arm is a set of config overrides on the experiment's base config (the env's preset). Arms
that change only planner or evaluation settings are evaluations of the base run; the others are
runs of their own that reuse the base run's datasets and context models where those match.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class Arm:
    column: str  # the paper's column this arm reproduces
    overrides: dict = field(default_factory=dict)  # dotted config keys -> values
    warm_start: str = "expert"  # which warm-start records form the row
    oracle: bool = False  # the row is the Oracle's return (no run of its own)
    run: str = ""  # run directory shared by arms that differ only in the rows they read ("": the slug)

    @property
    def slug(self) -> str:
        s = self.column.lower().replace("=", "").replace("+", "-").replace(" ", "-").replace(".", "p")
        return "".join(c for c in s if c.isalnum() or c == "-")

    @property
    def run_name(self) -> str:
        return self.run or self.slug


PROMPT_DT = {"agent": "prompt-dt"}
FOCAL = {"agent": "focal"}
CORRO = {"agent": "corro"}


@dataclass(frozen=True)
class Claim:
    """An ordering the paper reports, checked on our table: `above` - column a scores at least
    column b; `drops-more` - a[0] -> a[1] loses more return than b[0] -> b[1]."""

    kind: str
    a: tuple[str, ...]
    b: tuple[str, ...]

    def text(self) -> str:
        if self.kind == "above":
            return f"{self.a[0]} >= {self.b[0]}"
        return f"{self.a[0]} -> {self.a[1]} loses more than {self.b[0]} -> {self.b[1]}"

    def check(self, means: dict[str, float]) -> tuple[bool, str]:
        """(holds, the numbers) on our column means."""
        if self.kind == "above":
            x, y = means[self.a[0]], means[self.b[0]]
            return x >= y, f"{x:.3f} vs {y:.3f}"
        da, db = means[self.a[0]] - means[self.a[1]], means[self.b[0]] - means[self.b[1]]
        return da > db, f"drop {da:.3f} vs {db:.3f}"


def above(a: str, *others: str) -> tuple[Claim, ...]:
    return tuple(Claim("above", (a,), (b,)) for b in others)


@dataclass(frozen=True)
class Experiment:
    name: str
    table: str  # key of metadiffuser.experiments.paper_tables.PAPER
    title: str
    arms: tuple[Arm, ...]
    missing: tuple[str, ...] = ()  # paper columns this library does not implement yet
    claims: tuple[Claim, ...] = ()  # the paper's orderings, reported as holding or not
    dropped: tuple[Arm, ...] = ()  # arms `select_arms` (--arms) left out of this run

    @property
    def left_out(self) -> tuple[str, ...]:
        return tuple(a.column for a in self.dropped)


def _sweep(key: str, label: str, values) -> tuple[Arm, ...]:
    return tuple(Arm(f"{label}={v:g}" if isinstance(v, float) else f"{label}={v}", {key: v}) for v in values)


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "main",
            "main",
            "Table 1: average test return, expert warm-start data",
            (
                Arm("FOCAL", FOCAL, run="focal"),
                Arm("CVAE-Planner", {"diffusion.generator": "cvae"}),
                Arm("CORRO", CORRO, run="corro"),
                Arm("Prompt-DT", PROMPT_DT, run="prompt-dt"),
                Arm("MetaDiffuser"),
                Arm("Oracle", oracle=True),
            ),
            claims=above("MetaDiffuser", "FOCAL", "CVAE-Planner", "CORRO", "Prompt-DT") + above("CORRO", "FOCAL"),
        ),
        Experiment(
            "warm-start",
            "warm-start",
            "Table 2: warm-start data quality at meta-test time",
            tuple(Arm(f"Prompt-DT {q}", PROMPT_DT, warm_start=q, run="prompt-dt") for q in ("expert", "medium", "random"))
            + tuple(Arm(f"CORRO {q}", CORRO, warm_start=q, run="corro") for q in ("expert", "medium", "random"))
            + tuple(Arm(f"MetaDiffuser {q}", warm_start=q) for q in ("expert", "medium", "random")),
            claims=(
                *(Claim("above", (f"MetaDiffuser {q}",), (f"Prompt-DT {q}",)) for q in ("expert", "medium", "random")),
                *(Claim("above", (f"MetaDiffuser {q}",), (f"CORRO {q}",)) for q in ("expert", "medium", "random")),
                Claim("drops-more", ("Prompt-DT expert", "Prompt-DT random"), ("MetaDiffuser expert", "MetaDiffuser random")),
            ),
        ),
        Experiment(
            "representation",
            "representation",
            "Table 3: context representations",
            (Arm("CORRO", CORRO, run="corro"), Arm("Ours"), Arm("Ours+CORRO", {"context.encoder": "corro"}), Arm("Ours+GT", {"context.encoder": "gt"})),
            claims=above("Ours+GT", "Ours", "Ours+CORRO") + above("Ours+CORRO", "Ours") + above("Ours", "CORRO"),
        ),
        Experiment(
            "generative",
            "generative",
            "Table 4: generative models",
            (Arm("CVAE-Planner", {"diffusion.generator": "cvae"}), Arm("UDiffuser", {"diffusion.beta": 1.0}), Arm("MetaDiffuser")),
            claims=above("MetaDiffuser", "CVAE-Planner", "UDiffuser"),
        ),
        Experiment("dual-guide", "dual-guide", "Table 5: the dual guide's lambda", _sweep("planner.lam", "lambda", (0.0, 0.5, 1.0, 2.0))),
        Experiment("context-drop", "context-drop", "Table 7: context dropout beta", _sweep("diffusion.beta", "beta", (0.0, 0.1, 0.2, 0.3))),
        Experiment("diffusion-steps", "diffusion-steps", "Diffusion steps K", _sweep("diffusion.n_steps", "K", (20, 50, 100))),
        Experiment("guidance-weight", "guidance-weight", "Classifier-free guidance weight omega", _sweep("planner.omega", "omega", (1.2, 1.4, 1.6, 1.8, 2.0))),
        Experiment("history", "history", "Context history length h", _sweep("context.h", "h", (10, 20, 40))),
        Experiment(
            "train-data",
            "train-data",
            "Data the context encoder is trained on",
            (
                Arm("random", {"context.train_qualities": ("random",)}),
                Arm("mixed", {"context.train_qualities": ("expert", "random")}),
                Arm("expert", {"context.train_qualities": ("expert",)}),
            ),
        ),
    )
}


def select_arms(exp: Experiment, names: tuple[str, ...]) -> Experiment:
    """The experiment with only the arms named (a column, or its first word: "Prompt-DT" takes
    "Prompt-DT expert" / "medium" / "random"), and the Oracle, which costs no run: e.g. the paper's
    Meta-World table compares MetaDiffuser and Prompt-DT only, so CORRO's arms are left out there."""
    unknown = [n for n in names if not any(_names_arm(n, a) for a in exp.arms)]
    if unknown:
        raise ValueError(f"--arms {' '.join(map(repr, unknown))}: not a column of {exp.name}; its columns: {', '.join(a.column for a in exp.arms)}")
    keep = tuple(a for a in exp.arms if a.oracle or any(_names_arm(n, a) for n in names))
    return replace(exp, arms=keep, dropped=exp.dropped + tuple(a for a in exp.arms if a not in keep))


def _names_arm(name: str, arm: Arm) -> bool:
    return arm.column == name or arm.column.split(" ")[0] == name


def get_experiment(name: str) -> Experiment:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(f"unknown experiment {name!r}; choose from {', '.join(EXPERIMENTS)}") from None
