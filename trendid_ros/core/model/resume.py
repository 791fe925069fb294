"""Training checkpoints: what a killed training resumes from, exactly where it stopped.

A training run is a fixed sequence of phases (each stage 1 and stage 2 it trains: inputs
``auto`` trains several candidates, then the pick). The checkpoint holds, per rank, the
results of the phases done (selection progress) and the state of the one in progress at
the end of its last checkpointed epoch: F, G, the Trend parameters, the optimiser and the
scheduler, the early-stopping record (best score, its epoch and its weights), the training
generator and the torch, numpy and python generators' states, the epoch. It is written every
``every`` epochs and at the end of each phase, by rank 0 (after gathering the ranks' states),
to a temporary file beside ``path`` and renamed over it (a kill leaves the previous one).

Resume runs the same sequence again: done phases return their recorded results, the phase in
progress restarts from its recorded epoch with every state restored, so on the same machine
the result is bit-identical to an uninterrupted run. The run key (`run_key`: the training
config, the sessions' content keys, the world size, the base model) must match.

Test hook (hidden, for test/test_train_resume.py): with the environment variable
``TRENDID_TRAIN_KILL_AT=P:E`` (`KILL_AT_ENV`) every process of the run SIGKILLs itself right
after the checkpoint of phase P's (0-based, as the checkpoint numbers them) epoch E is on disk
(renamed into place), as a ``kill -9`` at exactly that point would: a test stops the training
where it wants, however fast the machine is.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trendid_ros.core.model.errors import ModelInputError
from trendid_ros.core.model.ranks import SINGLE, Ranks

FORMAT = 2
"""Version of the training-checkpoint layout."""
KILL_AT_ENV = 'TRENDID_TRAIN_KILL_AT'
"""The test hook's environment variable (module docstring): ``P:E``."""


def run_key(session_keys: Sequence[str], config: object, world: int, base: str = '') -> str:
    """Hash of what a resumed run must share with the run that wrote the checkpoint."""
    blob = json.dumps([FORMAT, list(session_keys), repr(config), world, base])
    return hashlib.sha256(blob.encode()).hexdigest()


def rng_states() -> dict[str, Any]:
    """States of the torch, numpy and python global generators."""
    return {
        'torch': torch.get_rng_state(),
        'numpy': np.random.get_state(),
        'python': random.getstate(),
    }


def set_rng_states(states: dict[str, Any]) -> None:
    """Inverse of `rng_states`."""
    torch.set_rng_state(states['torch'])
    np.random.set_state(states['numpy'])
    random.setstate(states['python'])


def state_of(parts: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint keeps of each part of a training loop (`fit`).

    A module's, optimiser's or schedule's ``state_dict()``, a generator's state, a tensor's
    (or a list of tensors') values.
    """
    out: dict[str, Any] = {}
    for k, v in parts.items():
        if isinstance(v, torch.Generator):
            out[k] = v.get_state()
        elif isinstance(v, torch.Tensor):
            out[k] = v.data
        elif isinstance(v, list):
            out[k] = [t.data for t in v]
        else:
            out[k] = v.state_dict()
    return out


def load_state(parts: dict[str, Any], state: dict[str, Any]) -> None:
    """Inverse of `state_of`: give every part its recorded state."""
    for k, v in parts.items():
        if isinstance(v, torch.Generator):
            v.set_state(state[k])
        elif isinstance(v, torch.Tensor | list):
            tensors, values = (v, state[k]) if isinstance(v, list) else ([v], [state[k]])
            with torch.no_grad():
                for t, value in zip(tensors, values, strict=True):
                    t.copy_(value)
        else:
            v.load_state_dict(state[k])


class Phase:
    """One phase of the run: its recorded result, or the loop state to resume from."""

    def __init__(self, owner: Checkpointer, index: int, result: Any, loop: Any) -> None:
        self.owner = owner
        self.index = index
        self.result = result
        """The phase's result from the checkpoint (None: it must run)."""
        self.loop = loop
        """The state of its loop at its last checkpointed epoch (None: start)."""

    def restore(self, parts: dict[str, Any]) -> dict[str, Any] | None:
        """Give ``parts`` and the global generators their states at the last checkpoint.

        Returns the loop's record (its ``epoch`` and what `save` kept besides); None: start.
        """
        if self.loop is not None:
            load_state(parts, self.loop)
            set_rng_states(self.loop['rng'])
        out: dict[str, Any] | None = self.loop
        return out

    def due(self, done: int) -> bool:
        """True where the loop's epoch ``done`` (1-based) ends with a checkpoint (`save`)."""
        o = self.owner
        return o.path is not None and o.every > 0 and done % o.every == 0

    def save(self, done: int, parts: dict[str, Any], **extra: Any) -> None:
        """Checkpoint the loop after its epoch ``done``: every part's state and ``extra``."""
        state = {'epoch': done, 'rng': rng_states(), **state_of(parts), **extra}
        self.owner.loop = (self.index, state)
        self.owner.write()
        if self.owner.kill_at == (self.index, done):  # the test hook: kill -9 right here
            self.owner.ranks.gather(None)  # every rank, once rank 0 has written
            os.kill(os.getpid(), signal.SIGKILL)

    def end(self, result: Any) -> None:
        """Record the phase's result (and checkpoint)."""
        o = self.owner
        if o.path is not None and self.index == len(o.results):
            o.results.append(result)
            o.loop = None
            o.write()


class Checkpointer:
    """Writes and reads a run's training checkpoint (module docstring).

    ``path`` None: no checkpoint (every phase runs, nothing is written).
    """

    def __init__(
        self,
        path: Path | None = None,
        every: int = 0,
        key: str = '',
        ranks: Ranks = SINGLE,
        resume: bool = False,
    ) -> None:
        if every < 0:
            raise ModelInputError(f'checkpoint interval must be >= 0 epochs, got {every}')
        self.path = path
        self.every = every
        self.key = key
        self.ranks = ranks
        self.results: list[Any] = []
        self.loop: tuple[int, Any] | None = None
        self.resumed_from: str | None = None
        """What the run resumed from, in words (None: it started afresh)."""
        self._next = 0
        hook = os.environ.get(KILL_AT_ENV)
        self.kill_at = tuple(int(v) for v in hook.split(':')) if hook else None
        """(phase, epoch) of the test hook (module docstring); None: unset."""
        if resume and path is not None and path.is_file():
            self._load(path)

    def _load(self, path: Path) -> None:
        try:
            blob = torch.load(path, map_location='cpu', weights_only=False)
        except Exception as err:  # any unreadable file is the same error
            raise ModelInputError(f'training checkpoint {path}: cannot read it: {err}') from err
        if not isinstance(blob, dict) or blob.get('format') != FORMAT:
            raise ModelInputError(f'training checkpoint {path}: not a format-{FORMAT} one')
        if blob.get('key') != self.key or blob.get('world') != self.ranks.world:
            raise ModelInputError(
                f'training checkpoint {path} is of another run (other sessions, training '
                f'options or process count: it has {blob.get("world")} processes, this run '
                f'{self.ranks.world}); delete it or train without --resume'
            )
        mine = blob['ranks'][self.ranks.rank]
        self.results = list(mine['results'])
        self.loop = mine['loop']
        where = (
            f'epoch {self.loop[1]["epoch"]} of phase {self.loop[0] + 1}'
            if self.loop is not None
            else f'the end of phase {len(self.results)}'
        )
        self.resumed_from = f'{path}: {len(self.results)} phases done, resuming at {where}'

    def begin(self) -> Phase:
        """The next phase of the run."""
        k = self._next
        self._next += 1
        result = self.results[k] if k < len(self.results) else None
        loop = self.loop[1] if self.loop is not None and self.loop[0] == k else None
        return Phase(self, k, result, loop)

    def write(self) -> None:
        """Write the results and the loop state of every rank (rank 0 writes)."""
        assert self.path is not None
        mine = {'results': self.results, 'loop': self.loop}
        ranks = self.ranks.gather(mine)
        if not self.ranks.main:
            return
        blob = {'format': FORMAT, 'key': self.key, 'world': self.ranks.world, 'ranks': ranks}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f'.{self.path.name}.')
        try:
            with os.fdopen(fd, 'wb') as f:
                torch.save(blob, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def remove(self) -> None:
        """Delete the checkpoint (the run finished and its model is written)."""
        if self.path is not None and self.ranks.main:
            self.path.unlink(missing_ok=True)
