"""The study's config: everything that decides a study's results, with each env's defaults and presets."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from mpr_ros.envs import env_names, env_spec, push
from mpr_ros.learners.dqn import DQNConfig
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.methods import get_method


@dataclass(frozen=True)
class StudyConfig:
    """Everything that decides a study's results (the number of workers does not).

    The defaults are Push's; ``StudyConfig.for_env("keep")`` starts from Keep's (the study_defaults of its
    EnvDescription, mpr_ros.envs).
    """

    env: str = "push"
    """Environment: a registered env (mpr_ros.envs.env_names())."""
    methods: tuple[str, ...] = ("dqn", "dqn+mpr-nors", "dqn+mpr-rs", "dpiqn", "dqn+triplet")
    """Methods to run, by their paper names."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """One run per method and seed (paper: 5 seeds)."""
    train_opponents: tuple = push.TRAIN_THRESHOLDS
    """Training set (paper): defender thresholds d (Push), puller triples (angle, distance, force) (Keep),
    pool shooter ids (Football)."""
    test_opponent: float | tuple[float, float, float] | int | None = push.TEST_THRESHOLD
    """The unseen test opponent (paper): its d (Push); on Keep None, a new random opponent per test episode
    from the paper's ranges, or one fixed triple; on Football None, the test shooters in turn, or one id."""
    unseen_opponents: tuple = ()
    """Keep: the unseen opponents of the representation picture besides the training ones (paper).
    Football: the test shooters."""
    total_steps: int = 50_000
    """Env steps of training per run (ego transitions)."""
    num_envs: int = 8
    """Episodes collected per iteration, one per env (Keep: PPO's collection, 64 in the paper)."""
    test_every: int = 1000
    """Env steps between tests (paper)."""
    test_episodes: int = 10
    """Episodes per test against the test opponent, greedy ego."""
    moving_average: int = 20
    """Tests averaged into one point of the curve (paper)."""
    num_sample: int = 200
    """Episodes per training opponent when estimating the joint-action tables (paper)."""
    resample_every: int = 10_000
    """MPR-RS: env steps between re-estimates of d2."""
    mds_episodes: int = 10
    """Episodes per opponent whose last 10 representations go into the MDS picture."""
    normalize_d2: bool = False
    """Divide d2 by its largest entry before fitting phi (not in the paper)."""
    defender_start: str = push.PushConfig.defender_start
    """Push: where the defender starts; PushConfig declares and checks it ("uniform": MPE's spawn, the
    ablation)."""
    num_projections: int = 100
    """Keep: random projections of the sliced Wasserstein estimate of d2."""
    pool: str = ""
    """Football: the shooter pool folder ('' = the pool shipped in the package)."""
    dqn: DQNConfig = field(default_factory=DQNConfig)
    """DQN and phi hyperparameters (Push)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO and phi hyperparameters (Keep)."""

    @classmethod
    def for_env(cls, env: str, **settings) -> StudyConfig:
        """A config with the defaults of ``env``, then ``settings``."""
        base = env_spec(env).study_defaults
        return cls(**{**base, "env": env, **settings})

    def validate(self) -> None:
        description = env_spec(self.env)
        if not self.methods:
            raise ValueError("no methods given")
        for m in self.methods:
            if get_method(m).learner != description.learner:
                raise ValueError(f"method {m!r} does not run on {self.env} (it takes "
                                 f"{description.learner} methods)")
        if len(set(self.methods)) != len(self.methods) or len(set(self.seeds)) != len(self.seeds):
            raise ValueError("methods and seeds must not repeat")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(f"seeds must be non-negative integers, got {self.seeds}")
        if len(self.train_opponents) < 2:
            raise ValueError("the training set needs at least 2 opponents for d2 to mean anything")
        description.validate_study(self)
        positive = {"num_envs": self.num_envs, "test_every": self.test_every,
                    "test_episodes": self.test_episodes, "moving_average": self.moving_average,
                    "num_sample": self.num_sample, "resample_every": self.resample_every,
                    "mds_episodes": self.mds_episodes, "num_projections": self.num_projections}
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if self.total_steps < self.test_every:
            raise ValueError(f"total_steps ({self.total_steps}) must be at least test_every "
                             f"({self.test_every}) so that the run is tested at least once")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(dqn=self.dqn.to_dict(), ppo=self.ppo.to_dict())
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: dict) -> StudyConfig:
        d = dict(d)
        d["dqn"] = DQNConfig.from_dict(d.get("dqn", {}))
        if "ppo" in d:
            d["ppo"] = PPOConfig.from_dict(d["ppo"])
        else:  # the env's default (Football's is Appendix D's), PPOConfig() for an env not registered here
            try:
                d["ppo"] = env_spec(d.get("env", "push")).study_defaults.get("ppo", PPOConfig())
            except ValueError:
                d["ppo"] = PPOConfig()
        for key in ("methods", "seeds"):
            if key in d:
                d[key] = tuple(d[key])
        for key in ("train_opponents", "unseen_opponents"):
            if key in d:  # JSON lists back to tuples; Keep's triples too
                d[key] = tuple(tuple(x) if isinstance(x, list) else x for x in d[key])
        if isinstance(d.get("test_opponent"), list):
            d["test_opponent"] = tuple(d["test_opponent"])
        return cls(**d)


def preset_names() -> tuple[str, ...]:
    """The study's --preset choices: every registered env's (demo and paper for the three)."""
    return tuple(sorted({p for name in env_names() for p in env_spec(name).study_presets}))
