"""Behaviour cloning: a torch policy observation -> action, fitted to recorded demonstrations.

The baseline every IRL result is compared with (lecture §13.3: "any regressor can be used to learn π").
Discrete actions: a classifier (cross-entropy). Box actions: a regressor (mean squared error), clipped to
the action bounds. Whole episodes are held out for validation and training stops early when the held-out
loss has not improved for ``patience`` epochs; the best epoch's weights are kept.

    >>> from irl_gym import demos, bc
    >>> policy = bc.train_bc(demos.load("runs/demos"))       # doctest: +SKIP
    >>> action, _ = policy.predict(obs)                        # doctest: +SKIP
    >>> policy.save("runs/bc")                                 # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import pathlib
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from irl_gym.atomic import save_npz_atomic
from irl_gym.demos import Demonstrations, DemonstrationError
from tqdm import tqdm

SCHEMA_VERSION = 1
POLICY_FILE = "policy.npz"


@dataclass
class BCConfig:
    """Hyper-parameters of behaviour cloning.

    Attributes:
        hidden: hidden layer sizes of the MLP.
        lr: Adam learning rate.
        batch_size: minibatch size (transitions).
        max_epochs: upper bound on training epochs.
        patience: stop after this many epochs without a better held-out loss.
        val_fraction: fraction of whole episodes held out (at least one episode when there are ≥ 2).
        weight_decay: Adam weight decay (L2).
        seed: seeds the split, the initialisation and the minibatch order.
    """

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-3
    batch_size: int = 256
    max_epochs: int = 300
    patience: int = 15
    val_fraction: float = 0.2
    weight_decay: float = 1e-5
    seed: int = 0


@dataclass
class BCHistory:
    """Per-epoch training and held-out loss and accuracy (accuracy: discrete actions only)."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_accuracy: list[float] = field(default_factory=list)
    best_epoch: int = -1


def _flat_dim(space: gym.Space) -> int:
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape))
    raise DemonstrationError(f"behaviour cloning supports Box and Discrete spaces, got {space}")


def _flatten_obs(space: gym.Space, obs: np.ndarray) -> np.ndarray:
    obs = np.asarray(obs)
    if isinstance(space, gym.spaces.Discrete):
        return np.eye(int(space.n))[obs.reshape(-1).astype(np.int64) - int(space.start)]
    return obs.reshape(len(obs), -1).astype(np.float32)


class BCPolicy:
    """A trained behaviour-cloning policy with an SB3-like ``predict``.

    Attributes:
        observation_space / action_space: the spaces it was trained on.
        net: the torch MLP (float32); inputs are standardised with the stored mean/std.
        history: the training curve.
    """

    def __init__(self, observation_space: gym.Space, action_space: gym.Space, hidden: tuple[int, ...], seed: int = 0):
        self.observation_space, self.action_space = observation_space, action_space
        self.hidden = tuple(int(h) for h in hidden)
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        in_dim, out_dim = _flat_dim(observation_space), _flat_dim(action_space)
        torch.manual_seed(seed)
        layers: list[nn.Module] = []
        d = in_dim
        for h in self.hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, out_dim))
        self.net = nn.Sequential(*layers)
        self.obs_mean = np.zeros(in_dim, np.float32)
        self.obs_std = np.ones(in_dim, np.float32)
        self.history = BCHistory()

    def _inputs(self, obs: np.ndarray) -> torch.Tensor:
        x = _flatten_obs(self.observation_space, obs)
        return torch.from_numpy(((x - self.obs_mean) / self.obs_std).astype(np.float32))

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        """Action(s) for one observation or a batch, as SB3's ``predict``: returns ``(action, None)``."""
        obs = np.asarray(observation)
        single = obs.shape == self.observation_space.shape or (obs.ndim == 0)
        batch = obs[None] if single else obs
        with torch.no_grad():
            out = self.net(self._inputs(batch)).numpy()
        if self.discrete:
            act = out.argmax(axis=1) + int(self.action_space.start)
        else:
            act = np.clip(out.reshape(len(out), *self.action_space.shape), self.action_space.low, self.action_space.high)
        return (act[0] if single else act), None

    # ------------------------------------------------------------------ save / load (data, no pickle)
    def save(self, directory: str | os.PathLike) -> pathlib.Path:
        """Write ``directory/policy.npz`` atomically (weights, standardisation, spaces, history)."""
        from minari.serialization import serialize_space  # lazy: heavy dependency, imported where used

        directory = pathlib.Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        meta = {
            "schema_version": SCHEMA_VERSION, "kind": "bc", "hidden": list(self.hidden),
            "observation_space": serialize_space(self.observation_space),
            "action_space": serialize_space(self.action_space), "history": asdict(self.history),
        }
        arrays = {f"param:{k}": v.detach().numpy() for k, v in self.net.state_dict().items()}
        return save_npz_atomic(directory / POLICY_FILE, {"__meta__": np.array(json.dumps(meta)), "obs_mean": self.obs_mean,
                                                         "obs_std": self.obs_std, **arrays})

    @classmethod
    def load(cls, directory: str | os.PathLike) -> "BCPolicy":
        from minari.serialization import deserialize_space  # lazy: heavy dependency, imported where used

        path = pathlib.Path(directory)
        path = path / POLICY_FILE if path.is_dir() else path
        if not path.is_file():
            raise FileNotFoundError(f"no behaviour-cloning policy at {str(path)!r}")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            if meta.get("schema_version", 0) > SCHEMA_VERSION:
                raise ValueError(f"{path}: policy schema {meta['schema_version']} is newer than this irl-gym reads")
            pol = cls(deserialize_space(meta["observation_space"]), deserialize_space(meta["action_space"]), tuple(meta["hidden"]))
            pol.net.load_state_dict({k.split(":", 1)[1]: torch.from_numpy(z[k]) for k in z.files if k.startswith("param:")})
            pol.obs_mean, pol.obs_std = z["obs_mean"], z["obs_std"]
            pol.history = BCHistory(**meta["history"])
        return pol


def _tensors(policy: BCPolicy, d: Demonstrations) -> tuple[torch.Tensor, torch.Tensor]:
    tr = d.transitions()
    x = policy._inputs(tr.obs)
    if policy.discrete:
        y = torch.from_numpy(np.asarray(tr.acts).reshape(-1).astype(np.int64) - int(policy.action_space.start))
    else:
        y = torch.from_numpy(np.asarray(tr.acts, dtype=np.float32).reshape(len(tr.acts), -1))
    return x, y


def _check_init(init: BCPolicy, fresh: BCPolicy) -> None:
    """Refuse a warm start from a policy of other spaces or another architecture than the one being trained."""
    from minari.serialization import serialize_space  # lazy: heavy dependency, imported where used

    for name in ("observation_space", "action_space"):
        if serialize_space(getattr(init, name)) != serialize_space(getattr(fresh, name)):
            raise DemonstrationError(f"init: the warm-start policy's {name} {getattr(init, name)} is not the "
                                     f"dataset's {getattr(fresh, name)}")
    if init.hidden != fresh.hidden:
        raise DemonstrationError(f"init: the warm-start policy has hidden sizes {init.hidden}, the config {fresh.hidden}")


def train_bc(demonstrations: Demonstrations, config: BCConfig | None = None, *, progress: bool = False,
             init: BCPolicy | None = None) -> BCPolicy:
    """Fit a behaviour-cloning policy; returns the policy with the best held-out loss.

    Args:
        demonstrations: any loaded Minari dataset with Box/Discrete spaces.
        config: hyper-parameters (defaults: :class:`BCConfig`).
        progress: show a progress bar over epochs.
        init: warm start: begin from a copy of this policy's weights and keep its input standardisation
            (``init`` itself is not modified); it must have the dataset's spaces and ``config.hidden``.
            ``None`` (default): a fresh initialisation and standardisation from the training split.

    Raises:
        DemonstrationError: no spaces or no episodes, or an ``init`` of other spaces or hidden sizes.
    """
    cfg = config or BCConfig()
    d = demonstrations
    if d.observation_space is None or d.action_space is None:
        raise DemonstrationError("behaviour cloning needs the dataset's observation and action spaces")
    if len(d) == 0:
        raise DemonstrationError("behaviour cloning needs at least one episode")
    policy = BCPolicy(d.observation_space, d.action_space, cfg.hidden, seed=cfg.seed)
    if init is not None:
        _check_init(init, policy)
    if len(d) >= 2:
        n_val = max(1, int(round(cfg.val_fraction * len(d))))
        train, val = d.split(min(n_val, len(d) - 1), seed=cfg.seed)
    else:
        train, val = d, d  # a single episode: no held-out data, early stopping watches the training loss
    if init is None:
        flat = _flatten_obs(d.observation_space, train.transitions().obs)
        policy.obs_mean = flat.mean(axis=0).astype(np.float32)
        std = flat.std(axis=0)
        policy.obs_std = np.where(std > 1e-3, std, 1.0).astype(np.float32)  # constant inputs: leave unscaled
    else:  # warm start: the same function of the observation to begin with
        policy.net.load_state_dict({k: v.clone() for k, v in init.net.state_dict().items()})
        policy.obs_mean, policy.obs_std = init.obs_mean.copy(), init.obs_std.copy()
    xt, yt = _tensors(policy, train)
    xv, yv = _tensors(policy, val)
    loss_fn = nn.CrossEntropyLoss() if policy.discrete else nn.MSELoss()
    opt = torch.optim.Adam(policy.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    best, best_state, bad = np.inf, None, 0
    epochs = range(cfg.max_epochs)
    if progress:

        epochs = tqdm(epochs, desc="bc", unit="epoch")
    for epoch in epochs:
        policy.net.train()
        perm = torch.randperm(len(xt), generator=gen)
        total = 0.0
        for i in range(0, len(xt), cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            loss = loss_fn(policy.net(xt[idx]), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        policy.net.eval()
        with torch.no_grad():
            out = policy.net(xv)
            vl = float(loss_fn(out, yv))
            acc = float((out.argmax(1) == yv).float().mean()) if policy.discrete else float("nan")
        h = policy.history
        h.train_loss.append(total / len(xt))
        h.val_loss.append(vl)
        h.val_accuracy.append(acc)
        if vl < best - 1e-6:
            best, bad, h.best_epoch = vl, 0, epoch
            best_state = {k: v.clone() for k, v in policy.net.state_dict().items()}
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    if best_state is not None:
        policy.net.load_state_dict(best_state)
    return policy
