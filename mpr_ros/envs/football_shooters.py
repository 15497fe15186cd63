"""The opponents of 1v1 Football: the shooter pool pi_0 .. pi_9 (paper, Section "1v1 Football" and
Appendix D).

Ten shooter policies, each pre-trained with PPO against its own goalkeeper (mpr_ros.studies.football_pool
trains them); the study trains against {pi_0, pi_0, pi_1, pi_2} and tests against pi_3 .. pi_9. The pool the
package ships lies in mpr_ros/data/football_pool (its README says how it was made).

Shooter network: an LSTM of 64 (the paper's main text says "LSTM policies"), a fully connected layer of 32
with tanh, and two heads on it: the 11 action logits and the value (CleanRL's recurrent PPO shares the trunk
the same way). It acts on its own observation, sampling from its policy: the pool's policies are stochastic,
as the paper's were. Files: ``shooter_<i>.safetensors`` (safetensors with JSON metadata: no pickle).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from mpr_ros.checkpoint import CheckpointError, load_checkpoint
from mpr_ros.envs import football

POOL_SIZE = 10
TRAIN_SHOOTERS = (0, 0, 1, 2)
"""The study's training set (paper): pi_0 twice on purpose, similar policies."""
TEST_SHOOTERS = (3, 4, 5, 6, 7, 8, 9)
SHIPPED_POOL = Path(__file__).resolve().parents[1] / "data" / "football_pool"
SHOOTER_KIND = "football_shooter"


class ShooterNet(nn.Module):
    """LSTM(64) -> fully connected 32 tanh -> 11 action logits and a value."""

    def __init__(self, rnn_hidden: int = 64, fc_hidden: int = 32):
        super().__init__()
        self.lstm = nn.LSTM(football.OBS_DIM, rnn_hidden, batch_first=True)
        self.fc = nn.Linear(rnn_hidden, fc_hidden)
        self.logits = nn.Linear(fc_hidden, len(football.SHOOTER_ACTIONS))
        self.value = nn.Linear(fc_hidden, 1)
        nn.init.orthogonal_(self.logits.weight, 0.01)
        nn.init.zeros_(self.logits.bias)

    def forward(self, obs: torch.Tensor, state=None):
        """obs (B, T, 14) -> logits (B, T, 11), values (B, T), LSTM state."""
        out, state = self.lstm(obs, state)
        h = torch.tanh(self.fc(out))
        return self.logits(h), self.value(h).squeeze(-1), state


class Shooter:
    """A pool shooter acting in episodes: keeps its LSTM state and samples from its policy."""

    def __init__(self, net: ShooterNet, label: str, seed: int | None = None):
        self.net = net.eval()
        self.label = label
        self.rng = np.random.default_rng(seed)
        self.state = None

    def reset(self) -> None:
        self.state = None

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> int:
        logits, _, self.state = self.net(torch.as_tensor(obs, dtype=torch.float32).view(1, 1, -1), self.state)
        p = torch.softmax(logits.view(-1), 0).double().numpy()
        return int(self.rng.choice(len(p), p=p / p.sum()))


def shooter_path(pool: Path, index: int) -> Path:
    return Path(pool) / f"shooter_{index}.safetensors"


def load_shooter(index: int, pool: Path = SHIPPED_POOL, seed: int | None = None) -> Shooter:
    """Shooter pi_<index> of the pool folder. Raises ValueError for an id not in the pool and
    CheckpointError for a file that is missing, damaged or not a shooter."""
    pool = Path(pool)
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise ValueError(f"shooter id must be an int >= 0, got {index!r}")
    path = shooter_path(pool, index)
    if not path.is_file():
        have = sorted(int(p.stem.split("_")[1]) for p in pool.glob("shooter_*.safetensors")
                      if p.stem.split("_")[1].isdigit())
        raise ValueError(f"shooter id {index} is not in the pool {pool} (it holds "
                         f"{', '.join(map(str, have)) or 'no shooters'}; make one with: python -m "
                         f"mpr_ros.studies.football_pool train --out {pool})")
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != SHOOTER_KIND:
        raise CheckpointError(f"{path} is not a football shooter (kind {meta.get('kind')!r}, expected "
                              f"{SHOOTER_KIND!r})")
    net = ShooterNet(meta["rnn_hidden"], meta["fc_hidden"])
    try:
        net.load_state_dict(tensors)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the shooter network: {e}") from None
    return Shooter(net, f"pi_{index}", seed)


def parse_shooter_ids(text: str, name: str = "shooters") -> tuple[int, ...]:
    """'0,0,1,2' -> (0, 0, 1, 2); a clear error for anything else."""
    try:
        ids = tuple(int(x) for x in str(text).split(",") if x.strip())
    except ValueError:
        raise ValueError(f"{name} must be a comma list of shooter ids such as '0,0,1,2', "
                         f"got {text!r}") from None
    if not ids or any(i < 0 or i >= POOL_SIZE for i in ids):
        raise ValueError(f"{name} must be shooter ids in 0..{POOL_SIZE - 1}, got {text!r}")
    return ids
