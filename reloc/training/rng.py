"""Every random generator of a training run, made in one registry, saved and restored together by name.

A run makes each generator it draws from here: ``rngs.torch("latent", device=...)``, ``rngs.numpy("synthesis")``,
``rngs.python(name)``, or ``rngs.source(name, obj)`` for a random source of another kind (an object with
``state_dict()`` and ``load_state_dict()``, e.g. a stream's place in its shuffled order). Each is seeded from
(base seed, rank, name) by ``derived_seed``; ``shared=True`` leaves the rank out, for what every process must draw
alike. ``state_dict()`` is what a checkpoint stores (``rng``, one entry per rank) and ``load_state_dict`` puts every
generator back by name.

What turns a forgotten generator into an error rather than a resumed run that silently drifts:
- restoring refuses states that lack a generator the run makes (MissingGeneratorError, naming it), that hold one
  the run does not make, or one of another kind (GeneratorStateError, naming it);
- saving or restoring seals the registry: a generator made afterwards would start from its seed in a resumed run
  while the uninterrupted run had drawn from it, so making one then raises (make every generator before training);
- in reloc/training only this module makes generators (tests/reloc/training/test_rng.py reads the sources).

Two kinds of randomness are remade from their seed wherever they are needed, so nothing of them is saved: the
generators of a ``transient()`` registry (the critic's pool of views, made again identically when a run resumes
in the critic stage), and the global torch generator seeded for a block by ``seeded_global`` (model
initialisation, whose result a resumed run takes from the checkpoint); the global state is restored after it.
"""

from __future__ import annotations

import random
import zlib
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from reloc.errors import GeneratorStateError, MissingGeneratorError

# A source's number in its derived seed; these keep the seeds the training's sources always had. A name not listed
# takes its CRC-32 above 2**32, which no listed number reaches.
SOURCES = {"data": 0, "crop": 1, "augment": 2, "latent": 3, "init": 4, "critic": 5, "critic_pool": 6,
           "synthesis": 7}


def source_number(name: str) -> int:
    return SOURCES[name] if name in SOURCES else (1 << 32) | zlib.crc32(name.encode())


def derived_seed(seed: int, rank: int, source: str) -> int:
    return int(np.random.SeedSequence([seed, rank, source_number(source)]).generate_state(1)[0])


@dataclass
class _Entry:
    kind: str
    get_state: Callable[[], Any]
    set_state: Callable[[Any], None]


class RngRegistry:
    """The generators of one process of a training run (``rank``), all seeded from ``seed``.

    ``saved=False``: a transient registry, whose generators are remade from their seeds whenever needed and never
    saved (see ``transient``).
    """

    def __init__(self, seed: int, rank: int = 0, *, saved: bool = True):
        self.seed, self.rank, self.saved = int(seed), int(rank), saved
        self._entries: dict[str, _Entry] = {}
        self._unsaved: set[str] = set()
        self._sealed: str | None = None  # "saved" or "restored", once it has been

    @property
    def names(self) -> tuple[str, ...]:
        """The generators whose states are saved, in the order they were made."""
        return tuple(self._entries)

    def derive(self, name: str, *, shared: bool = False) -> int:
        """The seed of source ``name`` (of this rank; ``shared``: the same on every rank)."""
        return derived_seed(self.seed, 0 if shared else self.rank, name)

    # --- making generators ----------------------------------------------------------------------------------

    def torch(self, name: str, *, device: str | torch.device = "cpu", shared: bool = False) -> torch.Generator:
        g = torch.Generator(device=device).manual_seed(self.derive(name, shared=shared))
        self._add(name, _Entry("torch", g.get_state, g.set_state))
        return g

    def numpy(self, name: str, *, shared: bool = False, entropy: int | Sequence[int] | None = None
              ) -> np.random.Generator:
        """A numpy Generator (PCG64) seeded by the derived seed, or by ``entropy`` where a source mixes in more."""
        g = np.random.default_rng(self.derive(name, shared=shared) if entropy is None else entropy)

        def set_state(state: Any) -> None:
            g.bit_generator.state = state

        self._add(name, _Entry("numpy", lambda: g.bit_generator.state, set_state))
        return g

    def python(self, name: str, *, shared: bool = False) -> random.Random:
        g = random.Random(self.derive(name, shared=shared))
        self._add(name, _Entry("python", g.getstate, lambda state: g.setstate(_as_tuples(state))))
        return g

    def source(self, name: str, obj: Any) -> Any:
        """Register ``obj``, a random source of another kind, made by the caller from ``derive(name)``: its
        ``state_dict()`` is saved and given back to its ``load_state_dict``. Its kind is its class's name."""
        self._add(name, _Entry(type(obj).__name__, obj.state_dict, obj.load_state_dict))
        return obj

    @contextmanager
    def seeded_global(self, name: str, *, shared: bool = False) -> Iterator[None]:
        """The global torch generator seeded for the block, and put back as it was after it (nothing saved: for
        what a resumed run does not redo, such as drawing the initial weights)."""
        self._claim(name)
        self._unsaved.add(name)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.derive(name, shared=shared))
            yield

    def transient(self) -> RngRegistry:
        """A registry of the same seed and rank whose generators are never saved: for what a run makes again,
        identically, wherever it needs it."""
        return RngRegistry(self.seed, self.rank, saved=False)

    def _claim(self, name: str) -> None:
        if name in self._entries or name in self._unsaved:
            raise ValueError(f"generator {name!r} is made twice; each source has one generator")
        if self._sealed is not None:
            raise RuntimeError(f"generator {name!r} is made after the generators were {self._sealed}: a resumed "
                               "run would start it from its seed where the uninterrupted run had drawn from it; "
                               "make every generator before training starts")

    def _add(self, name: str, entry: _Entry) -> None:
        self._claim(name)
        self._entries[name] = entry

    # --- saving and restoring -------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """``{name: {"kind", "state"}}`` of every generator (plain data and tensors: torch.load(weights_only))."""
        if not self.saved:
            raise RuntimeError("a transient registry's generators are remade from their seeds, never saved")
        self._sealed = "saved"
        return {name: {"kind": e.kind, "state": e.get_state()} for name, e in self._entries.items()}

    def load_state_dict(self, states: dict, *, where: str) -> None:
        """Put every generator back from ``states`` (a ``state_dict()``). ``where`` names the states in errors
        (e.g. ``PATH [rng.rank0]``). Refuses states that lack a generator of this registry, hold one it does not
        have, or hold one of another kind, before changing any."""
        if not self.saved:
            raise RuntimeError("a transient registry's generators are remade from their seeds, never restored")
        self._sealed = "restored"
        for name, entry in self._entries.items():
            if name not in states:
                raise MissingGeneratorError(
                    f"{where}: no state for generator {name!r}, which this run draws from (the checkpoint was "
                    f"written without it); continue it with the code that wrote it, or train anew", name)
            stored = states[name]
            kind = stored.get("kind") if isinstance(stored, dict) else None
            if kind != entry.kind or "state" not in stored:
                raise GeneratorStateError(f"{where}: generator {name!r} is stored as {kind!r}, this run makes it "
                                          f"as {entry.kind!r}", name)
        for name in states:
            if name not in self._entries:
                raise GeneratorStateError(f"{where}: holds generator {name!r}, which this run does not make; "
                                          "continue it with the code that wrote it, or train anew", name)
        for name, entry in self._entries.items():
            try:
                entry.set_state(states[name]["state"])
            except (KeyError, TypeError, ValueError, RuntimeError) as exc:
                raise GeneratorStateError(f"{where}: generator {name!r}: its stored state does not fit "
                                          f"({type(exc).__name__}: {exc})", name) from None


def _as_tuples(state: Any) -> Any:
    """random.Random's state with its nested lists made tuples again (what setstate takes)."""
    return tuple(_as_tuples(x) for x in state) if isinstance(state, (list, tuple)) else state
