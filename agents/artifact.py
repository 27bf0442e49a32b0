"""Agent files: a stable-baselines3 ``.zip`` that also says what it was trained for.

``save_agent`` writes the model with one extra archive member, ``hev_gym_agent.json``: the
algorithm, the powertrain (``config``, ``em_kw``), the env keyword arguments the policy's
observation depends on, the action set, the training cycles and steps, the seed, the command
and the commit that produced it. stable-baselines3 ignores the member, so the file still
loads with ``PPO.load``; :func:`load_agent` reads both and returns an :class:`Agent` with
stable-baselines3's ``predict`` protocol that answers with the env's own action — (EMA, GEN)
(a DQN's discrete choice mapped through the thesis' 25 % grid), or the machine power fraction
of an agent trained with ``action_type="power_split"`` — so every agent drives the plain
``hev_gym/PowerManager-v0`` (made with the agent's ``env_kwargs``) like any baseline.

Files are written atomically (a temporary file renamed over the target): an interrupted save
never leaves a truncated agent behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hev_gym.errors import ParameterError

if TYPE_CHECKING:
    from hev_gym.baselines.evaluate import LoadedPolicy

__all__ = [
    "FORMAT",
    "META_MEMBER",
    "PRETRAINED",
    "RANKING",
    "ActingOnly",
    "Agent",
    "AgentFileError",
    "agent_files",
    "agent_track",
    "curve_path",
    "load_agent",
    "load_policy",
    "pretrained_path",
    "pretrained_paths",
    "save_agent",
]

META_MEMBER = "hev_gym_agent.json"
FORMAT = "hev-gym-agent/1"
#: where the shipped agents lie, inside the package: one directory per benchmark track
#: (``pretrained/ema_gen/``, ``pretrained/power_split/``), each with its ``MANIFEST.md``, and
#: the benchmark's ranking of them (:data:`RANKING`)
PRETRAINED = Path(__file__).resolve().parent / "pretrained"


class AgentFileError(ParameterError):
    """An agent file is missing, not an agent, or damaged."""


def save_agent(model: Any, path: str | Path, metadata: Mapping[str, Any]) -> Path:
    """Save ``model`` (a stable-baselines3 algorithm) with ``metadata`` to ``path`` (.zip)."""
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_suffix(".zip")
    from hev_gym.atomic import atomic_replace, check_outputs

    path.parent.mkdir(parents=True, exist_ok=True)
    check_outputs(path.parent, [path.name])  # a user's file of that name is never replaced
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.zip")
    try:
        model.save(tmp)
        with zipfile.ZipFile(tmp, "a") as archive:
            archive.writestr(META_MEMBER, json.dumps({"format": FORMAT, **metadata}, indent=1))
        atomic_replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The ``hev_gym_agent.json`` of an agent file."""
    from hev_gym.inputs import check_name, open_input

    path = Path(check_name(path, "agent file", AgentFileError))
    if path.is_dir():
        raise AgentFileError(f"{path} is a directory, not an agent file; give the path of a "
                             ".zip file written by `hev-gym train` (its model.zip)")
    try:  # a regular file of at most MAX_AGENT_FILE_BYTES (a FIFO or a device is refused)
        with open_input(path, "agent file", AgentFileError, MAX_AGENT_FILE_BYTES) as f, \
                zipfile.ZipFile(f) as archive:
            info = archive.getinfo(META_MEMBER) if META_MEMBER in archive.namelist() else None
            if info is not None and info.file_size > MAX_META_BYTES:
                raise AgentFileError(f"{path}: its {META_MEMBER} is {info.file_size:,} bytes, "
                                     f"more than an agent's metadata ({MAX_META_BYTES:,}); the "
                                     "file is damaged or not an hev-gym agent")
            raw = None if info is None else archive.read(info)
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError) as exc:
        raise AgentFileError(f"{path} is not a readable agent file ({exc})") from None
    if raw is None:
        raise AgentFileError(
            f"{path} is a zip file but not an hev-gym agent, or a truncated one (no "
            f"{META_MEMBER}); agents are written by `hev-gym train`"
        )
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise AgentFileError(f"{path}: its {META_MEMBER} is damaged") from None
    if not isinstance(meta, dict):
        raise AgentFileError(f"{path}: its {META_MEMBER} is damaged (not a JSON object)")
    if meta.get("format") != FORMAT:
        raise AgentFileError(f"{path}: unknown agent format {meta.get('format')!r}; "
                             f"this hev-gym reads {FORMAT!r}")
    for key, ok, kind in _META_FIELDS:
        if key in meta and not ok(meta[key]):
            raise AgentFileError(f"{path}: its {META_MEMBER} is damaged ({key} must be "
                                 f"{kind}, got {meta[key]!r})")
    return meta


#: the largest agent file read (the shipped agents are ~150 kB; a large network's, with its
#: optimizer state, some hundred MB) and the largest metadata member (~2 kB written)
MAX_AGENT_FILE_BYTES = 1 << 30
MAX_META_BYTES = 1 << 20
#: the metadata entries every reader relies on, with their kinds
_META_FIELDS = (
    ("algo", lambda v: isinstance(v, str), "a string"),
    ("config", lambda v: isinstance(v, str), "a string"),
    ("em_kw", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
     and math.isfinite(v) and v > 0, "a number > 0"),
    ("env_kwargs", lambda v: isinstance(v, dict), "a table"),
)


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run torch on one thread inside the block, restoring its thread count after. A policy
    network this small gains nothing from more, and with another process keeping a core
    busy, two threads make an agent's actions many times slower (``benchmarks/bench_agent.py``
    measures it)."""
    import torch

    threads = torch.get_num_threads()
    if threads == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _plain_actor(policy: Any) -> Callable[[Any], Any] | None:
    """The actor's mean as one chain of torch functions (observation tensor -> mean action
    tensor), for the plain network stable-baselines3 builds by default -- a flatten
    features extractor, a ``Sequential`` of ``Linear`` and ``Tanh``/``ReLU`` layers and a
    ``Linear`` action net over a flat ``Box`` -- else None. Each function is the one the
    module's own ``forward`` calls, so the result is bit for bit the same; calling them
    directly leaves out ``nn.Module.__call__`` (hooks, seven times a step), about half of
    the remaining time of a 64 x 64 network (benchmarks/bench_agent.py)."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from torch import nn
    from torch.nn import functional

    if not (isinstance(policy.observation_space, spaces.Box)
            and len(policy.observation_space.shape) == 1
            and type(policy.pi_features_extractor) is FlattenExtractor
            and type(policy.mlp_extractor.policy_net) is nn.Sequential
            and type(policy.action_net) is nn.Linear):
        return None
    chain: list[Callable[[Any], Any]] = []
    for layer in (*policy.mlp_extractor.policy_net, policy.action_net):
        if type(layer) is nn.Linear:
            # (the parameters' values without their autograd: no graph is built, so no
            # torch.no_grad() a call; the same storage, so a later load still shows)
            w, b = layer.weight.detach(), None if layer.bias is None else layer.bias.detach()
            chain.append(lambda x, w=w, b=b: functional.linear(x, w, b))
        elif type(layer) is nn.Tanh:
            chain.append(torch.tanh)
        elif type(layer) is nn.ReLU and not layer.inplace:
            chain.append(torch.relu)
        else:
            return None

    def actor(obs: Any) -> Any:
        x = obs.float()  # preprocess_obs of a non-image Box
        for f in chain:
            x = f(x)
        return x

    return actor


def gaussian_mean_action(policy: Any) -> Callable[[np.ndarray], np.ndarray] | None:
    """The deterministic action of ``policy`` (a stable-baselines3 policy) as a function of an
    observation (one or a batch), where the policy is an actor-critic one with a diagonal
    Gaussian and no squashing (PPO's, A2C's); None for any other (use its ``predict``).

    It computes what ``policy.predict(obs, deterministic=True)`` computes -- the actor's
    features, latent and mean action, clipped to the action space -- with the same torch
    operations, so the actions are bit-for-bit the same; it leaves out what ``predict`` does
    around them on every call (switching each module to eval mode, building a distribution
    object to take its mean), most of a small network's time (benchmarks/bench_agent.py).
    The default network runs as :func:`_plain_actor`'s chain.
    """
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel

    if not (isinstance(policy, ActorCriticPolicy) and isinstance(policy.action_space, spaces.Box)
            and type(policy.action_dist) is DiagGaussianDistribution
            and not policy.squash_output):
        return None
    space = policy.action_space
    plain = _plain_actor(policy) if policy.device.type == "cpu" else None
    shape = policy.observation_space.shape

    def general(obs: Any) -> Any:
        features = BaseModel.extract_features(policy, obs, policy.pi_features_extractor)
        return policy.action_net(policy.mlp_extractor.forward_actor(features))

    def mean_action(observation: np.ndarray) -> np.ndarray:
        if policy.training:  # predict's eval mode (dropout, batch norm), set once
            policy.set_training_mode(False)
        observation = np.asarray(observation)
        if plain is not None and 1 <= observation.ndim <= 2 and observation.shape[-1:] == shape:
            vectorized = observation.ndim == 2  # obs_to_tensor of a flat Box on the CPU
            mean = plain(torch.as_tensor(observation.reshape((-1, *shape))))
        else:  # any other shape: predict's own checks and errors
            obs, vectorized = policy.obs_to_tensor(observation)
            with torch.no_grad():
                mean = general(obs)
        action = np.clip(mean.cpu().numpy().reshape((-1, *space.shape)), space.low, space.high)
        return action if vectorized else action.squeeze(axis=0)

    return mean_action


@dataclass
class Agent:
    """A trained policy and what it was trained for; SB3's ``predict`` protocol."""

    model: Any
    metadata: dict[str, Any]
    path: Path
    _mean_action: Callable[[np.ndarray], np.ndarray] | None = field(
        default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        policy = getattr(self.model, "policy", None)
        self._mean_action = None if policy is None else gaussian_mean_action(policy)

    @property
    def config(self) -> str:
        return str(self.metadata["config"])

    @property
    def em_kw(self) -> float:
        return float(self.metadata["em_kw"])

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The env keyword arguments the observation depends on (beyond config and em_kw)."""
        return dict(self.metadata.get("env_kwargs", {}))

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True):
        """The env action for ``observation`` (one or a batch) — (EMA, GEN), or the power
        fraction of an agent trained with ``action_type="power_split"`` — and the recurrent
        state (None)."""
        with one_torch_thread():
            if deterministic and state is None and self._mean_action is not None:
                action = self._mean_action(observation)
            else:
                action, state = self.model.predict(observation, state, episode_start,
                                                   deterministic)
        if self.metadata.get("action") == "thesis-discrete":
            from hev_gym.envs.wrappers import THESIS_ACTIONS

            action = THESIS_ACTIONS[np.asarray(action, dtype=np.int64)]
        return np.asarray(action, dtype=np.float32), state

    def check_powertrain(self, config: str, em_kw: float) -> None:
        """Refuse to drive a powertrain the agent was not trained for."""
        from hev_gym.plant.powertrain import get_config

        if get_config(config).name != self.config or float(em_kw) != self.em_kw:
            raise ParameterError(
                f"agent {self.path.name} was trained for {self.config} at {self.em_kw:g} kW; "
                f"pass --config {self.config} --em-kw {self.em_kw:g}"
            )


class ActingOnly:
    """What an agent loaded by :func:`load_agent` has in place of its optimizers: it is loaded
    to act, and building torch's optimizers imports ``torch._dynamo`` (their
    ``add_param_group`` is wrapped to keep it off), 2.5-3.5 s of every process that loads an
    agent here, a benchmark worker's or ``hev-gym evaluate``'s (``python
    benchmarks/bench_agent.py --load``). The file's optimizer state is read and dropped; any
    use of the optimizer (training the model further) raises AttributeError saying how to
    load the agent for that."""

    def __init__(self, params: Any, **kwargs: Any) -> None:
        pass

    def load_state_dict(self, state_dict: Any, strict: bool = True) -> None:
        pass  # (the saved optimizer state: not needed to act)

    def __getattr__(self, name: str) -> Any:
        raise AttributeError(
            f"the optimizer's {name!r}: this agent was loaded by hev_gym's load_agent to act, "
            "without its optimizers; load the file with stable-baselines3's own "
            "<Algorithm>.load(path) to train it further")


def _saved_policy_kwargs(path: Path) -> dict[str, Any]:
    """The ``policy_kwargs`` the model was saved with (stable-baselines3's ``data`` member)."""
    from stable_baselines3.common.save_util import json_to_data

    with zipfile.ZipFile(path) as archive:
        try:
            raw = archive.read("data")
        except KeyError:
            raise ValueError("no stable-baselines3 model in it (no 'data' member)") from None
    return dict(json_to_data(raw.decode("utf-8")).get("policy_kwargs") or {})


def load_agent(path: str | Path) -> Agent:
    """Load an agent file written by :func:`save_agent` (``hev-gym train``), to act: its
    model's optimizers are :class:`ActingOnly` (load the file with stable-baselines3's
    ``<Algorithm>.load`` to train it further)."""
    from hev_gym.agents.config import algo_class

    path = Path(path)
    meta = read_metadata(path)
    try:
        cls = algo_class(meta["algo"])
        policy_kwargs = {**_saved_policy_kwargs(path), "optimizer_class": ActingOnly}
        model = cls.load(path, device="cpu", custom_objects={"policy_kwargs": policy_kwargs})
    except KeyError as exc:
        raise AgentFileError(f"{path}: its {META_MEMBER} is damaged (no {exc} entry)") from None
    except ParameterError as exc:
        raise AgentFileError(f"{path}: {exc}") from None
    except Exception as exc:
        raise AgentFileError(f"{path}: the model cannot be loaded ({type(exc).__name__}: "
                             f"{exc})") from None
    return Agent(model=model, metadata=meta, path=path)


def load_policy(policy: str, config: str, em_kw: float) -> LoadedPolicy:
    """The agent of ``evaluate``'s policy ``agent:PATH`` or ``pretrained`` (the shipped one
    :func:`pretrained_path` picks for ``config`` at ``em_kw``), checked to be trained for that
    powertrain (registered with ``hev_gym.baselines.evaluate`` by ``hev_gym.agents``)."""
    from hev_gym.baselines.evaluate import LoadedPolicy
    from hev_gym.errors import require_extra

    require_extra("train", "stable_baselines3", "torch")
    if policy == "pretrained":
        path: str | Path = pretrained_path(config, em_kw)
    else:
        path = policy.removeprefix("agent:")
        if not path:
            raise ParameterError("--policy agent:PATH needs the path of an agent .zip file")
    agent = _loaded_agent(Path(path))
    agent.check_powertrain(config, em_kw)
    return LoadedPolicy(agent, agent.env_kwargs, str(agent.path))


#: agents :func:`load_policy` has loaded in this process, by file (path, size, modification
#: time): a benchmark's worker evaluates each agent on many cycles; at most this many kept
LOADED_AGENTS_MAX = 16
_loaded: dict[tuple[str, int, int], Agent] = {}


def _loaded_agent(path: Path) -> Agent:
    """:func:`load_agent` of ``path``, or the agent this process loaded from it before, if
    the file has not changed since (its deterministic actions do not depend on earlier
    calls)."""
    try:
        st = path.stat()
        key = (str(path), st.st_size, st.st_mtime_ns)
    except OSError:  # load_agent says what is wrong with it
        return load_agent(path)
    agent = _loaded.get(key)
    if agent is None:
        agent = load_agent(path)
        if len(_loaded) >= LOADED_AGENTS_MAX:
            _loaded.pop(next(iter(_loaded)))
        _loaded[key] = agent
    return agent


def agent_track(metadata: Mapping[str, Any]) -> str:
    """The benchmark track of an agent (``hev_gym.baselines.evaluate.TRACKS``): that of the
    ``action_type`` it was trained with (its ``env_kwargs``; default the thesis' (EMA, GEN))."""
    from hev_gym.baselines.evaluate import ACTION_TYPE_TRACK

    action_type = dict(metadata.get("env_kwargs") or {}).get("action_type", "ema_gen")
    if action_type not in ACTION_TYPE_TRACK:
        raise AgentFileError(f"unknown action_type {action_type!r} in the agent's "
                             f"{META_MEMBER}; valid: {', '.join(ACTION_TYPE_TRACK)}")
    return ACTION_TYPE_TRACK[action_type]


def agent_files(directory: Path, config: str, em_kw: float) -> list[tuple[int, Path]]:
    """``(seed, path)`` of the agent files named for ``config`` at ``em_kw`` kW
    (``<config>_<em_kw>kW_s<seed>.zip``) in ``directory`` and in its track subdirectories
    (``directory/<track>/``, :data:`hev_gym.baselines.evaluate.TRACKS`), by directory (the
    top first, then the tracks in their order) and seed."""
    from hev_gym.baselines.evaluate import TRACKS
    from hev_gym.plant.powertrain import get_config

    stem = f"{get_config(config).name}_{float(em_kw):g}kW_s"
    found = []
    for rank, d in enumerate([directory, *(directory / t for t in TRACKS)]):
        for p in d.glob(f"{stem}*.zip"):
            seed = p.stem[len(stem):]
            if seed.isdigit():
                found.append((rank, int(seed), p))
    return [(seed, p) for _, seed, p in sorted(found)]


def directory_track(path: Path) -> str | None:
    """The track an agent file's directory names (``.../<track>/<file>.zip``), or None."""
    from hev_gym.baselines.evaluate import TRACKS

    return path.parent.name if path.parent.name in TRACKS else None


def pretrained_paths(config: str, em_kw: float, track: str | None = None) -> list[Path]:
    """The shipped agents for ``config`` at ``em_kw`` kW (``PRETRAINED/<track>/
    <config>_<em_kw>kW_s<seed>.zip``), of every track or of ``track``, by track and seed;
    empty if none is shipped."""
    paths = [p for _, p in agent_files(PRETRAINED, config, em_kw)]
    return paths if track is None else [p for p in paths if directory_track(p) == track]


#: the ranking of the shipped agents by the benchmark (``agent_ranking.json`` of a full
#: ``hev-gym benchmark`` run on them, copied here): ``--policy pretrained``'s choice
RANKING = "ranking.json"
#: the track ``--policy pretrained`` prefers when the ranking does not cover what is shipped
PREFERRED_TRACKS = ("power_split", "ema_gen")


def _ranked_best(config: str, em_kw: float, shipped: list[Path]) -> Path | None:
    """The best shipped agent by :data:`RANKING`, if it ranks exactly the shipped files."""
    path = PRETRAINED / RANKING
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        entries = [e for e in doc["agents"] if (e["config"], float(e["em_kw"]))
                   == (config, float(em_kw))]
    except (OSError, ValueError, KeyError, TypeError):
        return None  # a damaged ranking: the fallback rule
    have = {p.relative_to(PRETRAINED).as_posix() for p in shipped}
    if not entries or {e["file"] for e in entries} != have:
        return None  # stale (agents added or removed since): the fallback rule
    best = min(entries, key=lambda e: e["rank"])
    return PRETRAINED / best["file"]


def pretrained_path(config: str, em_kw: float) -> Path:
    """The shipped agent ``--policy pretrained`` uses for ``config`` at ``em_kw`` kW: the
    benchmark's best (rank 1 in :data:`RANKING`: the least mean % above DP over the
    *training* cycles) when the ranking covers exactly the agents shipped for that
    powertrain; otherwise the lowest seed of the first track of :data:`PREFERRED_TRACKS`
    that has one."""
    from hev_gym.plant.powertrain import get_config

    name = get_config(config).name
    paths = pretrained_paths(name, em_kw)
    if not paths:
        shipped = sorted(p.relative_to(PRETRAINED).as_posix()
                         for p in PRETRAINED.glob("**/*.zip"))
        raise ParameterError(
            f"no pretrained agent for {name} at {float(em_kw):g} kW; "
            f"shipped: {', '.join(shipped) or 'none'} (train one with `hev-gym train`)"
        )
    best = _ranked_best(name, em_kw, paths)
    if best is not None:
        return best
    for track in PREFERRED_TRACKS:
        of_track = [p for p in paths if directory_track(p) == track]
        if of_track:
            return of_track[0]
    return paths[0]


def curve_path(agent_path: str | Path) -> Path:
    """The learning curve shipped beside an agent file (``<stem>.curve.csv``)."""
    agent_path = Path(agent_path)
    return agent_path.with_name(f"{agent_path.stem}.curve.csv")
