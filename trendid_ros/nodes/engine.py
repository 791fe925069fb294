"""The node's compute, ROS-free: the decision on an image, and the Trend worker thread.

Decision (on the executor thread, never waits for an update): features f = F(image); for the
K candidate depths a_k evenly spaced in [depth_min_mm, depth_max_mm],
(mu_k, sigma_k) = TrendPosterior.predict(f, a_k, t) with the newest posterior, and the
policy's choice k* (``max_in_tolerance``: argmax_k P(|w - target| <= tol); ``explore``:
uniform).

Trend worker (its own thread): takes labelled grasps in order from an unbounded FIFO (one per
grasp cycle, so it holds only the backlog). For each it first appends the grasp to the
journal (write, flush, fsync: on disk before anything acts on it, and off the decision
thread, where a 640x480 record's compression and fsync would hold decisions up for tens of
ms), then scores it against the posterior it had before (the online NLL), applies
``TrendTracker.add`` and swaps the new immutable posterior in with one reference assignment,
which the next decision reads. A reset goes through the same FIFO (its journal marker too),
so it is journaled in order with the grasps, but decisions see its prior at once: ``reset``
swaps the prior posterior in before it returns, and grasps queued before it are journaled
without being applied (the reset discards them anyway, as a journal refit does). Stopping
journals what is still queued, without updating. A journal refit at start calls the same
:meth:`TrendWorker.apply` in the caller's thread, so a restarted node reaches the same state.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from trendid_ros.core.model import GraspModel, TrackerConfig, TrendPosterior, TrendTracker
from trendid_ros.core.policy import choose_depth
from trendid_ros.core.session import FloatArray, Grasp, ImageArray
from trendid_ros.nodes.journal import Journal, JournalError
from trendid_ros.nodes.params import NodeParams

FeatArray = npt.NDArray[np.float32]


@dataclass(frozen=True)
class Decision:
    """The node's answer to one image."""

    depths_mm: FloatArray
    """(K,) candidate depths, mm."""
    mu_g: FloatArray
    """(K,) predicted mean weight, g."""
    sigma_g: FloatArray
    """(K,) predicted std, g."""
    index: int
    """Chosen candidate."""
    feat: FeatArray
    """(Df,) features of the image (kept for the Trend update)."""

    @property
    def depth_mm(self) -> float:
        """Chosen insertion depth, mm."""
        return float(self.depths_mm[self.index])


def candidate_depths(p: NodeParams) -> FloatArray:
    """a_k = depth_min + k (depth_max - depth_min) / (K - 1), k = 0..K-1."""
    return np.linspace(p.depth_min_mm, p.depth_max_mm, p.num_candidates)


def decide(
    model: GraspModel,
    posterior: TrendPosterior,
    image_mm: ImageArray,
    t_s: float,
    p: NodeParams,
    rng: np.random.Generator,
) -> Decision:
    """Predict for the K candidates and choose one (module docstring)."""
    feat = model.features(image_mm[None])[0]
    depths = candidate_depths(p)
    mu, sigma = posterior.predict(model, feat, depths, t_s)
    k = choose_depth(depths, mu, sigma, p.target_weight_g, p.tolerance_g, p.policy, rng)
    return Decision(depths, mu, sigma, int(k), feat)


def gaussian_nll(y: float, mu: float, sigma: float) -> float:
    """(y - mu)^2 / (2 sigma^2) + log(2 pi sigma^2) / 2, nats."""
    return 0.5 * ((y - mu) / sigma) ** 2 + math.log(sigma) + 0.5 * math.log(2 * math.pi)


@dataclass(frozen=True)
class LabelledItem:
    """One labelled grasp for the worker: features, executed depth, weight, time."""

    feat: FeatArray
    """(Df,) features of the grasp's image."""
    depth_mm: float
    """Executed depth, mm."""
    weight_g: float
    """Weight, g."""
    t_s: float
    """Grasp time (image stamp), s."""
    image_mm: ImageArray | None = None
    """The grasp's image, for the journal (None: not journaled)."""
    decided_depth_mm: float = math.nan
    """Depth the decision asked for, mm (journaled alongside)."""


@dataclass(frozen=True)
class Update:
    """What one Trend update did."""

    posterior: TrendPosterior
    """The new posterior."""
    nll: float
    """NLL of the grasp under the posterior before it (the online, prequential score)."""
    seconds: float
    """Time spent in ``TrendTracker.add``."""
    since_reset: int
    """Labelled grasps applied since the start or the last reset."""


_RESET = object()
_STOP = object()


class TrendWorker:
    """Applies labelled grasps to a TrendTracker on a thread of its own (module docstring)."""

    def __init__(
        self,
        model: GraspModel,
        config: TrackerConfig,
        on_update: Callable[[Update | None], None],
        on_error: Callable[[Exception], None],
        journal: Journal | None = None,
        on_labelled: Callable[[], None] | None = None,
    ) -> None:
        """Worker for ``model``; callbacks run on the worker thread.

        ``on_labelled`` after each grasp is journaled (or taken, without a journal), before
        its update; ``on_update`` after each update (None after a reset); ``on_error`` when a
        journal write or an update raised (the worker goes on with the next item).
        """
        self._model = model
        self._tracker = TrendTracker(model, config)
        self._on_update = on_update
        self._on_error = on_error
        self._journal = journal
        self._on_labelled = on_labelled
        self._stopping = False
        self._busy = False
        self._fifo: deque[object] = deque()
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name='trend-worker', daemon=True)
        self._since_reset = 0
        self._resets_queued = 0
        self._prior: TrendPosterior = self._tracker.posterior
        self.posterior: TrendPosterior = self._prior
        """The newest posterior (replaced whole, so reading it is thread-safe)."""

    def apply(self, item: LabelledItem) -> Update:
        """One update, in the caller's thread (the worker and the journal refit use this)."""
        before = self.posterior
        mu, sigma = before.predict(self._model, item.feat, np.array([item.depth_mm]), item.t_s)
        nll = gaussian_nll(item.weight_g, float(mu[0]), float(sigma[0]))
        t0 = time.perf_counter()
        post = self._tracker.add(item.feat, item.depth_mm, item.weight_g, item.t_s)
        seconds = time.perf_counter() - t0
        self._since_reset += 1
        with self._cv:
            if not self._resets_queued:  # else a reset came meanwhile: decisions keep its prior
                self.posterior = post
        return Update(post, nll, seconds, self._since_reset)

    def reset_now(self) -> None:
        """Forget the Trend state, in the caller's thread."""
        self._tracker.reset()
        self._since_reset = 0
        self.posterior = self._tracker.posterior

    @property
    def since_reset(self) -> int:
        """Labelled grasps applied since the start or the last reset."""
        return self._since_reset

    def start(self) -> None:
        """Start the worker thread."""
        self._thread.start()

    def submit(self, item: LabelledItem) -> None:
        """Queue a labelled grasp (returns at once)."""
        self._put(item)

    def reset(self) -> None:
        """Back to the prior for every decision from now on; the reset itself is queued.

        The grasps queued before it are journaled, then discarded with the tracker's state.
        """
        with self._cv:
            self._resets_queued += 1
            self.posterior = self._prior
            self._fifo.append(_RESET)
            self._cv.notify_all()

    def pending(self) -> int:
        """Queued items not yet applied."""
        with self._cv:
            return len(self._fifo)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Journal what is queued (no more updates), then end the thread."""
        with self._cv:
            self._stopping = True
            self._fifo.append(_STOP)
            self._cv.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until the FIFO is empty and no update runs; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._fifo or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def _journal_item(self, item: object) -> None:
        """Append a grasp or a reset marker to the journal (durably) before acting on it."""
        journal = self._journal
        try:
            if journal is not None and item is _RESET:
                journal.append_reset()
            elif (
                journal is not None
                and isinstance(item, LabelledItem)
                and item.image_mm is not None
            ):
                grasp = Grasp(item.image_mm, item.depth_mm, item.weight_g, item.t_s)
                journal.append_grasp(grasp, item.decided_depth_mm)
        except JournalError as e:
            self._on_error(e)  # the cell goes on; diagnostics report the fault
        if isinstance(item, LabelledItem) and self._on_labelled is not None:
            self._on_labelled()

    def _reset_queued(self) -> bool:
        with self._cv:
            return self._resets_queued > 0

    def _put(self, item: object) -> None:
        with self._cv:
            self._fifo.append(item)
            self._cv.notify_all()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._fifo:
                    self._cv.wait()
                item = self._fifo.popleft()
                self._busy = item is not _STOP
            if item is _STOP:
                return
            try:
                self._journal_item(item)
                if self._stopping:
                    continue
                if item is _RESET:
                    self.reset_now()
                    with self._cv:
                        self._resets_queued -= 1
                    self._on_update(None)
                elif isinstance(item, LabelledItem) and not self._reset_queued():
                    self._on_update(self.apply(item))
            except Exception as e:  # an update must never end the worker
                self._on_error(e)
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()
