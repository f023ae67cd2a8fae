"""The numbers the paper reports (mean returns), transcribed from its tables for comparison.

These are reference values, printed beside ours and never used as results. Environments:
point-robot, ant-dir, cheetah-dir, cheetah-vel, walker-param, hopper-param. Each table maps
env -> column -> mean return; `ORACLE` is Table 1's Oracle column, the denominator of the
paper's fractions.
"""

from __future__ import annotations

from metadiffuser.evaluation.report import fraction_of_oracle

ENVS = ("point-robot", "ant-dir", "cheetah-dir", "cheetah-vel", "walker-param", "hopper-param")


def _table(columns: tuple, rows: dict[str, tuple]) -> dict[str, dict]:
    return {env: dict(zip(columns, vals)) for env, vals in rows.items()}


ORACLE = {"point-robot": -3.97, "ant-dir": 314.4, "cheetah-dir": 943.4, "cheetah-vel": -32.4, "walker-param": 447.2, "hopper-param": 429.6}

PAPER: dict[str, dict[str, dict]] = {
    # Table 1 (table:averge return)
    "main": _table(
        ("FOCAL", "CVAE-Planner", "CORRO", "Prompt-DT", "MetaDiffuser", "Oracle"),
        {
            "point-robot": (-5.99, -6.11, -5.59, -5.04, -4.48, -3.97),
            "ant-dir": (151.3, 130.6, 193.3, 213.2, 247.7, 314.4),
            "cheetah-dir": (680.9, 759.4, 823.5, 931.7, 936.2, 943.4),
            "cheetah-vel": (-82.5, -87.1, -56.2, -51.3, -45.9, -32.4),
            "walker-param": (245.6, 187.9, 300.5, 287.7, 368.3, 447.2),
            "hopper-param": (203.6, 157.3, 289.3, 265.2, 356.4, 429.6),
        },
    ),
    # Table 2 (table:robustness)
    "warm-start": _table(
        ("MetaDiffuser expert", "MetaDiffuser medium", "MetaDiffuser random", "Prompt-DT expert", "Prompt-DT medium", "Prompt-DT random"),
        {
            "point-robot": (-4.48, -4.54, -4.61, -5.04, -5.17, -5.85),
            "ant-dir": (247.7, 238.9, 213.8, 213.2, 154.7, 40.1),
            "cheetah-dir": (936.2, 930.3, 916.7, 931.7, 922.6, 913.9),
            "cheetah-vel": (-45.9, -50.2, -55.8, -51.3, -125.6, -208.4),
            "walker-param": (368.3, 357.9, 341.6, 287.7, 200.1, 64.7),
            "hopper-param": (356.4, 337.0, 319.6, 265.2, 159.6, 82.6),
        },
    ),
    # Table 3 (table:representation abla)
    "representation": _table(
        ("CORRO", "Ours", "Ours+CORRO", "Ours+GT"),
        {
            "point-robot": (-5.59, -4.48, -4.43, -4.02),
            "ant-dir": (193.3, 247.7, 251.3, 282.9),
            "cheetah-dir": (823.5, 936.2, 936.9, 939.7),
            "cheetah-vel": (-56.2, -45.9, -44.6, -41.1),
            "walker-param": (300.5, 368.3, 377.0, 394.1),
            "hopper-param": (289.3, 356.4, 361.3, 382.5),
        },
    ),
    # Table 4 (table:generative model)
    "generative": _table(
        ("CVAE-Planner", "UDiffuser", "MetaDiffuser"),
        {
            "point-robot": (-6.11, -7.48, -4.48),
            "ant-dir": (130.6, 53.2, 247.7),
            "cheetah-dir": (759.4, 614.7, 936.2),
            "cheetah-vel": (-87.1, -121.7, -45.9),
            "walker-param": (187.9, 135.2, 368.3),
            "hopper-param": (157.3, 103.5, 356.4),
        },
    ),
    # Table 5 (table:dual guide): lambda
    "dual-guide": _table(
        ("lambda=0", "lambda=0.5", "lambda=1", "lambda=2"),
        {
            "point-robot": (-4.57, -4.48, -4.74, -4.89),
            "ant-dir": (210.3, 214.6, 247.7, 238.3),
            "cheetah-dir": (924.2, 936.2, 929.7, 916.0),
            "cheetah-vel": (-52.9, -49.9, -45.9, -48.6),
            "walker-param": (326.5, 330.6, 347.2, 368.3),
            "hopper-param": (293.3, 307.2, 328.1, 356.8),
        },
    ),
    # Table 7 (table:context drop): beta
    "context-drop": _table(
        ("beta=0", "beta=0.1", "beta=0.2", "beta=0.3"),
        {
            "point-robot": (-4.86, -4.61, -4.71, -4.48),
            "ant-dir": (234.9, 241.3, 247.7, 224.8),
            "cheetah-dir": (936.2, 915.4, 909.6, 873.8),
            "cheetah-vel": (-48.3, -49.8, -47.4, -45.9),
            "walker-param": (346.5, 349.6, 368.3, 357.8),
            "hopper-param": (347.1, 356.8, 336.9, 343.3),
        },
    ),
    # table:abla on k: diffusion steps
    "diffusion-steps": _table(
        ("K=20", "K=50", "K=100"),
        {
            "point-robot": (-4.41, -4.52, -4.48),
            "ant-dir": (243.1, 248.0, 247.7),
            "cheetah-dir": (927.2, 935.2, 936.2),
            "cheetah-vel": (-47.6, -45.4, -45.9),
            "walker-param": (360.3, 364.8, 368.3),
            "hopper-param": (351.5, 356.4, 360.2),
        },
    ),
    # table: omega (appendix)
    "guidance-weight": _table(
        ("omega=1.2", "omega=1.4", "omega=1.6", "omega=1.8", "omega=2.0"),
        {
            "point-robot": (-4.48, -4.51, -4.55, -4.52, -4.49),
            "ant-dir": (244.9, 247.7, 243.2, 241.1, 246.0),
            "cheetah-dir": (935.9, 933.1, 935.7, 932.2, 936.2),
            "cheetah-vel": (-45.5, -45.3, -45.9, -46.7, -46.1),
            "walker-param": (367.1, 362.6, 369.1, 368.3, 375.0),
            "hopper-param": (355.4, 353.7, 362.1, 358.1, 356.4),
        },
    ),
    # table:abla on h (appendix; Point-Robot is not in it)
    "history": _table(
        ("h=10", "h=20", "h=40"),
        {
            "ant-dir": (247.7, 248.3, 249.2),
            "cheetah-dir": (936.2, 936.9, 936.7),
            "cheetah-vel": (-45.9, -44.6, -45.7),
            "walker-param": (360.9, 368.3, 371.9),
            "hopper-param": (349.4, 356.4, 362.0),
        },
    ),
    # table:abla on train data quality: data the context encoder is trained on
    "train-data": _table(
        ("random", "mixed", "expert"),
        {
            "point-robot": (-4.51, -4.49, -4.48),
            "ant-dir": (240.2, 258.4, 247.7),
            "cheetah-dir": (936.3, 936.4, 936.2),
            "cheetah-vel": (-46.8, -43.4, -45.9),
            "walker-param": (359.4, 381.5, 368.3),
            "hopper-param": (341.1, 375.2, 356.4),
        },
    ),
}


# Appendix Table "MetaWorld" (table:robustness on metaworld): random / expert warm-start only, no
# Oracle (the paper ran Meta-World v2; this library runs v3, the version Meta-World 3.1.1 ships)
for _env, (_pr, _pe, _mr, _me) in {
    "metaworld-reach": (3686.4, 4358.5, 4671.3, 4708.7),
    "metaworld-push": (3638.1, 4010.2, 4226.3, 4352.4),
    "metaworld-pick-place": (3524.1, 3994.6, 4161.3, 4205.8),
}.items():
    PAPER["warm-start"][_env] = {"Prompt-DT random": _pr, "Prompt-DT expert": _pe, "MetaDiffuser random": _mr, "MetaDiffuser expert": _me}


def paper_value(table: str, env: str, column: str) -> float | None:
    return PAPER.get(table, {}).get(env, {}).get(column)


def paper_fraction(table: str, env: str, column: str) -> float | None:
    """The paper's number as a fraction of its Oracle (oracle/x for negative returns)."""

    v, o = paper_value(table, env, column), ORACLE.get(env)
    return None if v is None or o is None else fraction_of_oracle(v, o)
