"""1v1 Football (paper Section "1v1 Football", Appendix D) on Google Research Football (gfootball 2.10.2).

Needs the football extra: ``scripts/football-install``. This module imports without it; building an env
without it raises ``FootballNotInstalledError``, whose message names that command.

Env card
--------
Agents
    ``shooter`` (the opponent; gfootball's left team, attacking the goal at x = +1) and ``goalkeeper`` (the
    ego agent; the right team's goalkeeper, defending that goal). The engine also needs a goalkeeper on the
    shooter's team (without one it stops the game for good within a few steps): he stands in the other goal,
    lazy and not controllable, and takes no part.
Actions (gfootball default action set, indices in ``SHOOTER_ACTIONS`` / ``GOALKEEPER_ACTIONS``)
    shooter ``Discrete(11)``: idle, the 8 directions, shot, release direction.
    goalkeeper ``Discrete(12)``: idle, the 8 directions, long pass, release direction, sliding.
    As in gfootball, each agent acts in its own frame: "right" is towards the opponent's goal for both.
Observations (float32, shape ``(OBS_DIM,) = (14,)``, labels ``OBS_LABELS``)
    ``[own position (2), own direction (2), opponent position (2), opponent direction (2),
    ball position (3), ball direction (3)]`` in the agent's own frame (gfootball's coordinates: x in
    [-1, 1] with the agent's own goal at x = -1, y in [-0.42, 0.42]; a direction is the movement per step).
Rounds
    Start: the shooter on the midpoint of the edge of the penalty area, ``(ROUND_START_X, 0)``, with the
    ball at his feet; the goalkeeper in the middle of the goal, ``(1, 0)``.
    End, whichever comes first: the shooter scores ("goal"); the goalkeeper holds the ball ("caught");
    the ball leaves play ("out": a miss or a corner, the shooter cannot score in that round any more);
    ``round_steps`` (30) steps pass ("time").
    Reward at the end of each round: goalkeeper -1 for "goal" and +1 otherwise; the shooter gets the
    negative (zero-sum); 0 at every other step. The next round starts at once, inside the same episode:
    the observation returned with a round's last reward is already the first one of the next round.
Episodes
    ``episode_steps`` (150) steps, so several rounds; they end by truncation only. A round still running
    when the episode is truncated ends without a reward (it did not end by the rules).
Engine
    One gfootball engine per env, reused for every round and episode (gfootball's own reset puts the
    players back; it does not rebuild the engine). Headless (render=False), raw observations straight
    from the engine; no gym wrappers. Steps go to the engine core (FootballEnvCore) directly: gfootball's
    FootballEnv wrapper deep-copies every observation for each agent and mirrors the whole dictionary for
    the right-hand agent; we read the 14 numbers we need and mirror those (``wrapper=True`` steps through
    the wrapper instead; the tests hold the two to the same observations, rewards and outcomes).
    ``bench/football_steps.py`` measures what each choice saves.
    Each round gets its own engine seed drawn from the env's generator, so ``reset(seed)`` reproduces
    an episode given the same actions.

Choices where the paper is silent
    The edge of the penalty area is at x = 0.7 (gfootball's pitch: x = +-1 are the goal lines; its
    penalty area is about 0.3 deep). A ball out of play ends the round with the goalkeeper's +1 (the
    shot missed). The engine's "stochastic" mode (deterministic=False) with offsides off.
"""
from __future__ import annotations

import sys
import types
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

INSTALL_COMMAND = "scripts/football-install"
GFOOTBALL_VERSION = "2.10.2"
SCENARIO = "mpr_ros_1v1"
"""Name of our scenario module under gfootball.scenarios (registered in sys.modules, no file written)."""

# gfootball's default action set (football_action_set.action_set_v1): 0 idle, 1..8 left, top_left, top,
# top_right, right, bottom_right, bottom, bottom_left, 9 long_pass, 12 shot, 14 release_direction, 16 sliding.
SHOOTER_ACTIONS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 14)
GOALKEEPER_ACTIONS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 14, 16)
_DIRECTIONS = ("left", "top_left", "top", "top_right", "right", "bottom_right", "bottom", "bottom_left")
SHOOTER_ACTION_LABELS = ("idle",) + _DIRECTIONS + ("shot", "release_direction")
GOALKEEPER_ACTION_LABELS = ("idle",) + _DIRECTIONS + ("long_pass", "release_direction", "sliding")
SHOOT = SHOOTER_ACTION_LABELS.index("shot")
OBS_LABELS = ("self_x", "self_y", "self_dx", "self_dy", "opp_x", "opp_y", "opp_dx", "opp_dy",
              "ball_x", "ball_y", "ball_z", "ball_dx", "ball_dy", "ball_dz")
OBS_DIM = len(OBS_LABELS)
ROUND_START_X = 0.7
BALL_AHEAD = 0.01
"""The ball starts this far in front of the shooter (at his feet; gfootball's academy scenarios use 0.02)."""
OUTCOMES = ("goal", "caught", "out", "time")


class FootballNotInstalledError(ImportError):
    """The football extra (gfootball) is missing; the message says how to install it."""


def _require_gfootball():
    """Import the gfootball modules we use, or raise FootballNotInstalledError naming the install command."""
    try:
        import gfootball_engine
        from gfootball.env import config as gf_config
        from gfootball.env import football_env
    except ImportError as exc:
        raise FootballNotInstalledError(
            f"1v1 Football needs the football extra (gfootball {GFOOTBALL_VERSION}), which this Python "
            f"({sys.executable}) cannot import ({exc}). Install it from the repository root with: "
            f"{INSTALL_COMMAND}   (README, section Football)") from None
    return gfootball_engine, gf_config, football_env


def _build_scenario(builder) -> None:
    """gfootball scenario: the shooter with the ball on the penalty area's edge, the goalkeeper in goal."""
    import gfootball_engine as libgame
    roles = libgame.e_PlayerRole
    cfg = builder.config()
    # Rounds end by our rules (FootballMatch); the engine's own limit only has to be out of their way.
    cfg.game_duration = 10_000
    cfg.deterministic = False
    cfg.offsides = False
    cfg.end_episode_on_score = True
    cfg.end_episode_on_out_of_play = True
    cfg.end_episode_on_possession_change = True
    builder.SetBallPosition(ROUND_START_X + BALL_AHEAD, 0.0)
    builder.SetTeam(libgame.e_Team.e_Left)
    # The engine stops the game for good within a few steps when a team has no goalkeeper, so the shooter's
    # team keeps one in its own goal, lazy (no built-in AI) and not controllable: 1.7 away, it takes no part.
    builder.AddPlayer(-1.0, 0.0, roles.e_PlayerRole_GK, True, False)
    builder.AddPlayer(ROUND_START_X, 0.0, roles.e_PlayerRole_CF)
    builder.SetTeam(libgame.e_Team.e_Right)
    # Right-team coordinates are mirrored by the engine: -1 is the right team's own goal line, i.e. x = +1.
    builder.AddPlayer(-1.0, 0.0, roles.e_PlayerRole_GK)


def _register_scenario() -> None:
    # gfootball loads a scenario with importlib.import_module('gfootball.scenarios.<level>'), which returns
    # what sys.modules holds: so our scenario needs no file inside the installed package.
    name = f"gfootball.scenarios.{SCENARIO}"
    if name not in sys.modules:
        module = types.ModuleType(name, _build_scenario.__doc__)
        module.build_scenario = _build_scenario
        sys.modules[name] = module


@dataclass(frozen=True)
class FootballConfig:
    """Round and episode lengths and engine options; defaults are the paper's 1v1 Football."""

    round_steps: int = 30
    """Steps after which a round ends if nothing else ended it."""
    episode_steps: int = 150
    """Steps per episode (several rounds); episodes end by truncation."""
    physics_steps_per_frame: int = 10
    """Engine physics steps per env step (gfootball's default: one env step is 0.1 s of play)."""

    def __post_init__(self) -> None:
        for name in ("round_steps", "episode_steps", "physics_steps_per_frame"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")


def _check_action(action: object, n: int, name: str) -> int:
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) \
            or not 0 <= action < n:
        raise ValueError(f"{name} action must be an int in 0..{n - 1}, got {action!r}")
    return int(action)


SHOOTER_INDEX = 1
"""The shooter's index in his team (0 is the idle goalkeeper the engine needs, see _build_scenario)."""


def _agent_obs(raw: dict, own: int, opp: int) -> np.ndarray:
    # In each agent's own view (gfootball mirrors the right agent's) its team is "left_team".
    return np.concatenate([raw["left_team"][own], raw["left_team_direction"][own], raw["right_team"][opp],
                           raw["right_team_direction"][opp], raw["ball"], raw["ball_direction"]]
                          ).astype(np.float32)


_MIRROR = np.array([-1, -1, -1, -1, -1, -1, -1, -1, -1, -1, 1, -1, -1, 1], np.float32)
"""gfootball's 180-degree rotation of the goalkeeper's view: positions and directions negated in x and y,
the ball's height and vertical speed kept (observation_rotation.rotate_points, rotate_3d_point)."""


def _core_obs(raw: dict) -> tuple[np.ndarray, np.ndarray]:
    """(shooter_obs, goalkeeper_obs) from the engine core's observation (the left team's view)."""
    shooter = _agent_obs(raw, SHOOTER_INDEX, 0)
    keeper = np.concatenate([shooter[4:8], shooter[0:4], shooter[8:]]) * _MIRROR
    return shooter, keeper


class FootballMatch:
    """One gfootball engine playing 1v1 rounds: the stepping core under FootballParallelEnv and the benches.

    ``step`` returns ``(shooter_obs, goalkeeper_obs, goalkeeper_reward, outcome, truncated)``; ``outcome``
    is None while the round goes on, else one of ``OUTCOMES`` (and the observations are those of the next
    round's start). ``rounds`` counts the rounds that ended in this episode.
    """

    def __init__(self, config: FootballConfig = FootballConfig(), seed: int | None = None,
                 wrapper: bool = False) -> None:
        if not isinstance(config, FootballConfig):
            raise ValueError(f"config must be a FootballConfig, got {type(config).__name__}")
        _, gf_config, football_env = _require_gfootball()
        from gfootball.env import football_action_set, observation_rotation
        _register_scenario()
        self.config = config
        self.np_random = np.random.default_rng(seed)
        self._gf_config = gf_config.Config({
            "level": SCENARIO,
            "players": ["agent:left_players=1,right_players=1"],
            "action_set": "default",
            "physics_steps_per_frame": config.physics_steps_per_frame,
            "real_time": False,
            "render": False,
            "dump_full_episodes": False,
            "dump_scores": False,
            "write_video": False,
            "game_engine_random_seed": self._draw_engine_seed(),
        })
        self._env = football_env.FootballEnv(self._gf_config)
        self._core = None if wrapper else self._env._env
        action_set = football_action_set.get_action_set(self._gf_config)
        self._shooter_actions = [action_set[i] for i in SHOOTER_ACTIONS]
        # the wrapper turns the right-hand agent's actions round the same way it mirrors its view
        self._keeper_actions = [observation_rotation.flip_single_action(action_set[i], self._gf_config)
                                for i in GOALKEEPER_ACTIONS]
        self.t = 0
        self.round_t = 0
        self.rounds = 0
        self._started = False
        self._obs: tuple[np.ndarray, np.ndarray] | None = None

    def _draw_engine_seed(self) -> int:
        return int(self.np_random.integers(0, 2_000_000_000))

    def _observe(self, raw: list[dict]) -> tuple[np.ndarray, np.ndarray]:
        # raw[0] is the left agent's view, raw[1] the right agent's, already mirrored by gfootball.
        return _agent_obs(raw[0], SHOOTER_INDEX, 0), _agent_obs(raw[1], 0, SHOOTER_INDEX)

    def _new_round(self) -> tuple[np.ndarray, np.ndarray]:
        self._gf_config["game_engine_random_seed"] = self._draw_engine_seed()
        self.round_t = 0
        if self._core is None:
            self._obs = self._observe(self._env.reset())
        else:
            self._core.reset()
            self._obs = _core_obs(self._core._observation)  # observation() would deep-copy it
        return self._obs

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Start an episode (its first round). Returns (shooter_obs, goalkeeper_obs)."""
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.t = 0
        self.rounds = 0
        self._started = True
        return self._new_round()

    def step(self, shooter_action: int, goalkeeper_action: int
             ) -> tuple[np.ndarray, np.ndarray, float, str | None, bool]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.t >= self.config.episode_steps:
            raise RuntimeError(f"episode ended after {self.config.episode_steps} steps; call reset()")
        a = _check_action(shooter_action, len(SHOOTER_ACTIONS), "shooter")
        b = _check_action(goalkeeper_action, len(GOALKEEPER_ACTIONS), "goalkeeper")
        if self._core is None:
            raw, _, engine_done, _ = self._env.step([SHOOTER_ACTIONS[a], GOALKEEPER_ACTIONS[b]])
            left = raw[0]
        else:
            left, _, engine_done, _ = self._core.step([self._shooter_actions[a], self._keeper_actions[b]])
        self.t += 1
        self.round_t += 1
        if left["score"][0] > 0:
            outcome = "goal"
        elif left["ball_owned_team"] == 1:
            outcome = "caught"
        elif left["game_mode"] != 0 or left["score"][1] > 0:
            outcome = "out"
        elif self.round_t >= self.config.round_steps or engine_done:
            outcome = "time"
        else:
            outcome = None
        truncated = self.t >= self.config.episode_steps
        reward = 0.0
        if outcome is not None:
            self.rounds += 1
            reward = -1.0 if outcome == "goal" else 1.0
            if not truncated:
                return (*self._new_round(), reward, outcome, truncated)
        self._obs = self._observe(raw) if self._core is None else _core_obs(left)
        return (*self._obs, reward, outcome, truncated)

    def close(self) -> None:
        self._env.close()


class FootballParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv face of 1v1 Football: agents ``shooter`` and ``goalkeeper`` (the ego).

    Infos carry ``round_outcome`` (None or one of ``OUTCOMES``) and ``rounds`` (rounds ended so far).
    """

    metadata = {"name": "football_1v1_v0", "render_modes": []}

    def __init__(self, config: FootballConfig = FootballConfig(), render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (football_1v1_v0 does not render), "
                             f"got {render_mode!r}")
        self.render_mode = render_mode
        self.config = config
        self.possible_agents = ["shooter", "goalkeeper"]
        self.agents: list[str] = []
        self._match = FootballMatch(config)
        self._action_spaces = {"shooter": spaces.Discrete(len(SHOOTER_ACTIONS)),
                               "goalkeeper": spaces.Discrete(len(GOALKEEPER_ACTIONS))}
        box = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self._observation_spaces = {a: box for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    @property
    def match(self) -> FootballMatch:
        """The underlying FootballMatch."""
        return self._match

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        shooter, keeper = self._match.reset(seed=seed)
        self.agents = self.possible_agents[:]
        return {"shooter": shooter, "goalkeeper": keeper}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("episode over; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions must hold one action per live agent; missing {missing}")
        shooter, keeper, reward, outcome, truncated = self._match.step(actions["shooter"],
                                                                       actions["goalkeeper"])
        agents = self.agents
        if truncated:
            self.agents = []
        info = {"round_outcome": outcome, "rounds": self._match.rounds}
        return ({"shooter": shooter, "goalkeeper": keeper}, {"shooter": -reward, "goalkeeper": reward},
                {a: False for a in agents}, {a: truncated for a in agents}, {a: dict(info) for a in agents})

    def close(self) -> None:
        self._match.close()
