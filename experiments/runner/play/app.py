"""The interactive loop of ``python -m experiments.play``: a person (or the oracle in the
person's seat) and the policy share one game, and ``rnd_dagger_jax.host_gate.HostGate``
says, frame by frame, who drives.

One ``tick`` handles the events, then does at most one thing: a frame (observe, the
driver's action, record the label, step the env), a slice of the countdown before a
hand-over, a slice of a pause, or a look at the retrain running in its worker thread. The
clock (``play.clock``) paces the frames: real time (10 decisions a second) while the
person drives or watches, ``speedup`` times faster while the policy drives alone.

Everything a resumed session needs is checkpointed (``records.Checkpoints``) after every
round, on quit, and every ``autosave`` seconds of play: the gate (``HostGate.save``: the
dataset, the learner, the counters, the open round), the env's state, this loop's own
state (its PRNG key, clock, totals, episodes) and the open round's frame records.
A quit in the middle of a frame (during its countdown) saves the gate as it was before
that frame's decision, so the resumed session makes it again, identically.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import json
import math
import pathlib
import sys
import time
import warnings
from typing import Any, List, Optional

import jax
import numpy as np

from experiments.runner.play import figures
from experiments.runner.play.clock import CLOCKS, frame_seconds, pace
from experiments.runner.play.controls import DEFAULT_KEYS, Input, load_bindings, pygame_module
from experiments.runner.play.game import ENVS, EXPERTS, METHODS, Sizes, build_session, preset_sizes, shared_game
from experiments.runner.play.records import Checkpoints, read_jsonl, round_file, write_json, write_jsonl
from experiments.runner.play.sound import Beeper
from experiments.runner.play.view import CHART_FRAMES, Scene, View, make_map

FORMAT = 1  # of the session folder
TRAIL = 300  # positions drawn behind the agent
METHOD_NAMES = {"rnd_dagger": "RND-DAgger", "hg_dagger": "HG-DAgger"}
ENV_NAMES = {"racecar": "RaceCar", "maze": "Maze"}
# What a resumed session must share with the one it continues (the rest, such as the
# speedup or the countdown, changes only how the session is paced).
RUN_FIELDS = ("env", "method", "expert", "preset", "rounds", "labels", "initial_labels", "seed",
              "session_overrides", "hyper_overrides")


@dataclasses.dataclass
class PlayConfig:
    """The session a person plays (the command's flags)."""

    env: str = "racecar"
    method: str = "rnd_dagger"
    expert: str = "keyboard"
    preset: str = "quick"
    rounds: Optional[int] = None  # None: the preset's
    labels: Optional[int] = None
    initial_labels: Optional[int] = None
    speedup: float = 20.0
    countdown: float = 1.5
    seed: int = 0
    out: Optional[pathlib.Path] = None  # None: results/play-<env>-<method>-<expert>
    resume: bool = False
    keys: pathlib.Path = DEFAULT_KEYS
    clock: str = "real"
    fps: float = 30.0
    autosave: float = 60.0  # seconds of play between checkpoints within a round (0: off)
    sound: bool = True
    evaluate: bool = True  # the policy alone on the preset's evaluation episodes after each round
    stay_open: Optional[bool] = None  # keep the window after the session (None: with the keyboard)
    session_overrides: dict = dataclasses.field(default_factory=dict)  # SessionConfig fields
    hyper_overrides: dict = dataclasses.field(default_factory=dict)  # HyperParams fields

    def check(self) -> "PlayConfig":
        """Every flag's value, or a ValueError naming it and what is allowed."""
        from experiments.runner import presets
        for flag, value, allowed in (("--env", self.env, ENVS), ("--method", self.method, METHODS),
                                     ("--expert", self.expert, EXPERTS), ("--clock", self.clock, tuple(CLOCKS))):
            if value not in allowed:
                raise ValueError(f"{flag} {value!r} is invalid; allowed: {', '.join(allowed)}")
        if self.preset not in presets.ENV_SPECS[self.env].presets:
            allowed = ", ".join(presets.ENV_SPECS[self.env].presets)
            raise ValueError(f"--preset {self.preset!r} is invalid for --env {self.env}; allowed: {allowed}")
        for flag, value in (("--rounds", self.rounds), ("--labels", self.labels),
                            ("--initial-labels", self.initial_labels)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"{flag} {value!r} is invalid; allowed: an int >= 1")
        for flag, value, lo, hi in (("--speedup", self.speedup, 1.0, 100.0), ("--countdown", self.countdown, 0.0, 10.0),
                                    ("--fps", self.fps, 1.0, 240.0),
                                    ("--autosave", self.autosave, 0.0, math.inf)):
            if not (isinstance(value, (int, float)) and lo <= value <= hi):
                raise ValueError(f"{flag} {value!r} is invalid; allowed: a number in [{lo:g}, {hi:g}]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"--seed {self.seed!r} is invalid; allowed: an int >= 0")
        if self.clock == "virtual" and self.expert != "oracle":
            raise ValueError("--clock virtual is invalid with --expert keyboard; allowed: --clock real "
                             "(a person plays in real time), or --expert oracle")
        if self.out is None:
            self.out = pathlib.Path("results") / f"play-{self.env}-{self.method}-{self.expert}"
        self.out = pathlib.Path(self.out)
        return self

    def sizes(self) -> Sizes:
        base = preset_sizes(self.env, self.method, self.preset)
        return Sizes(self.rounds or base.rounds, self.labels or base.labels,
                     self.initial_labels or base.initial_labels)

    def run_record(self) -> dict:
        s = self.sizes()
        rec = {k: getattr(self, k) for k in RUN_FIELDS}
        rec.update(rounds=s.rounds, labels=s.labels, initial_labels=s.initial_labels)
        return {"format": FORMAT, **json.loads(json.dumps(rec, default=str))}


def check_out(cfg: PlayConfig) -> None:
    """``--out`` and ``--resume`` agree with what the folder holds."""
    out = cfg.out
    run = out / "run.json"
    if cfg.resume:
        if not run.exists():
            raise ValueError(f"--resume: --out {out} holds no play session to resume")
        old = json.loads(run.read_text())
        mine = cfg.run_record()
        diff = sorted(k for k in set(old) | set(mine) if old.get(k) != mine.get(k))
        if diff:
            raise ValueError(f"--resume: --out {out} holds another session (differs in: "
                             + ", ".join(f"{k} = {old.get(k)!r} there, {mine.get(k)!r} here" for k in diff) + ")")
        metrics = out / "metrics.json"
        if metrics.exists() and json.loads(metrics.read_text()).get("play", {}).get("finished"):
            raise ValueError(f"--resume: the session in --out {out} is finished; choose another --out")
    elif out.exists() and any(out.iterdir()):
        if run.exists():
            raise ValueError(f"--out {out} already holds a play session; pass --resume to continue it, "
                             "or choose another --out")
        raise ValueError(f"--out {out} is not empty and holds no play session; choose another --out")


@dataclasses.dataclass
class Pending:
    """A frame decided (observed) but not yet stepped: it waits for its countdown."""

    decision: Any
    pre_state: Any  # the gate's state before the decision (a quit now saves this)
    countdown_s: float = 0.0
    countdown_end: Optional[float] = None


@dataclasses.dataclass
class Retrain:
    kind: str  # "initial" (the fit on D0) or "round"
    round_index: int
    t0: float
    estimate_s: Optional[float]  # the last retrain of this kind in this process (None: it compiles)
    future: Any


def _fmt_time(s: float) -> str:
    m, s = divmod(max(s, 0.0), 60.0)
    return f"{int(m)}:{s:04.1f}"


class PlayApp:
    """One play session. ``run()`` loops until the session ends or the person quits;
    tests call ``tick()`` themselves, posting pygame events between ticks."""

    def __init__(self, cfg: PlayConfig, clock=None, screen=None, stream=None, reuse: Optional["PlayApp"] = None):
        """``clock``: a clock class (called with the session's time so far) instead of
        ``cfg.clock``'s (tests: ``VirtualClock`` with the keyboard). ``reuse``: an app of
        the same session whose compiled pieces (game, session, gate, evaluation) this one
        takes, for ``--resume`` only: every bit of state is then read from the checkpoint
        (tests: one compile)."""
        from rnd_dagger_jax.host_gate import HostGate
        self.cfg = cfg.check()
        check_out(cfg)
        self.stream = stream if stream is not None else sys.stdout
        self.messages: collections.deque = collections.deque(maxlen=4)
        self.bindings = load_bindings(cfg.env, cfg.keys)
        self.sizes = cfg.sizes()
        self.person_gate = cfg.expert == "keyboard"  # HG-DAgger: the person's key is the gate
        k_gate, self.key, self.k_eval = jax.random.split(jax.random.key(cfg.seed), 3)
        if reuse is not None:
            if not cfg.resume or reuse.cfg.run_record() != cfg.run_record():
                raise ValueError("PlayApp(reuse=...): allowed only with resume=True, for the same session")
            self.game, self.scfg, self.session = reuse.game, reuse.scfg, reuse.session
            self.hp_kwargs, self.not_table4 = reuse.hp_kwargs, reuse.not_table4
            self.gate, self._evaluate = reuse.gate, reuse._evaluate
        else:
            self.game = shared_game(cfg.env)
            self.scfg, hp, self.hp_kwargs, self.not_table4, self.session = build_session(
                self.game, cfg.method, cfg.preset, cfg.seed, self.sizes, cfg.session_overrides, cfg.hyper_overrides)
            self.gate = HostGate(self.session, hp, k_gate, person=self.person_gate)
            self._evaluate = None

        self.view = View(make_map(self.game), screen,
                         caption=f"{METHOD_NAMES[cfg.method]} on {ENV_NAMES[cfg.env]}: play the expert")
        self.input = Input(self.bindings)
        self.input.open_gamepads()
        self.beeper = Beeper(cfg.sound, stream=sys.stderr)
        for msg in self.input.messages:
            self._say(msg)
        if self.beeper.message and cfg.sound:
            self.messages.append(self.beeper.message)
        self.checkpoints = Checkpoints(cfg.out)
        self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="retrain")
        self._compiled: set = set()
        if cfg.evaluate and self._evaluate is None:  # compiled in the worker while D0 is played
            self._evaluate = self._executor.submit(self._compile_evaluate)

        # the loop's own state (saved with every checkpoint)
        self.frame = 0
        self.episode = 0
        self.episode_t = 0
        self.episode_return = 0.0
        self.first = True
        self.takeover = False
        self.clock_s = 0.0
        self.totals = dict(drive_s=0.0, watch_s=0.0, countdown_s=0.0, paused_s=0.0, retrain_s=0.0, late_s=0.0)
        self.iterations: List[dict] = []
        self.episodes: List[dict] = []
        self.warnings: List[str] = []
        self.retrains: List[dict] = []
        self.round_frames: List[dict] = []

        resumed = self._restore() if cfg.resume else False
        if not resumed:
            cfg.out.mkdir(parents=True, exist_ok=True)
            write_json(cfg.out / "run.json", cfg.run_record())
            self._reset_env()
        self.clock = (clock or CLOCKS[cfg.clock])(offset=self.clock_s)
        self.next_due = self.clock.now()
        self.last_save = self.clock.now()
        self.last_draw = -math.inf
        self.pending: Optional[Pending] = None
        self.retrain: Optional[Retrain] = None
        self.prev_person = False  # the person drove the last frame (in this process)
        self.paused = False
        self.pause_t0 = 0.0
        self.mark: Optional[str] = None
        self.stopping = False
        self.running = True
        self.over = self.gate.finished
        self.last_decision = None
        self._frame_times: collections.deque = collections.deque(maxlen=64)
        self.chart: collections.deque = collections.deque(maxlen=CHART_FRAMES)
        self.trail: collections.deque = collections.deque(maxlen=TRAIL)
        for r in self.round_frames[-CHART_FRAMES:]:
            self.chart.append(self._chart_point(r))
        for r in self.round_frames[-TRAIL:]:
            self.trail.append((r["pos"][0], r["pos"][1], r["driver"] == "person"))
        self._say(("resumed " if resumed else "") + f"session in {cfg.out}")

    # --- the pieces the loop calls -------------------------------------------------------
    def _compile_evaluate(self):
        """The policy's evaluation alone on ``n_eval_episodes`` of the session's vectorised
        episodes (``Rollout.evaluate_counted``), compiled ahead of time."""
        from rnd_dagger_jax.rollout import Learner
        ro, method, hp = self.session.rollout, self.cfg.method, self.gate.hp

        def evaluate(params, rnd, stats, thresholds, key):
            act = ro.policy_act_fn(Learner(params, rnd, stats, thresholds), method, hp)
            return ro.evaluate_counted(act, key)
        s = self.gate.state
        return jax.jit(evaluate).lower(s.policy.params, s.rnd, s.stats, s.thresholds, self.k_eval).compile()

    def _say(self, msg: str) -> None:
        self.messages.append(msg)
        print(f"play: {msg}", file=self.stream)

    def _reset_env(self) -> None:
        self.key, k = jax.random.split(self.key)
        self.env_state, self.look = self.game.reset(k)
        self.first, self.episode_t, self.episode_return = True, 0, 0.0

    @property
    def round_index(self) -> int:
        """The open round: 0 while D0 is collected, then 1..K (during a retrain: the round
        being closed; the worker thread moves the gate on)."""
        if getattr(self, "retrain", None) is not None:
            return self.retrain.round_index
        return 0 if self.gate.initial else self.gate.iteration + 1

    @property
    def method(self) -> str:
        return self.cfg.method

    def person_action(self) -> np.ndarray:
        """What the person does now: the keys held (keyboard) or the oracle's action."""
        if self.cfg.expert == "oracle":
            return self.look.oracle
        return self.input.action()

    # --- commands ------------------------------------------------------------------------
    def _command(self, name: str) -> None:
        if name == "quit":
            self.stopping = True
        elif name == "pause":
            if self.over or self.retrain is not None:
                return
            self.paused = not self.paused
            now = self.clock.now()
            if self.paused:
                self.pause_t0 = now
                self._say("paused")
            else:
                self.totals["paused_s"] += now - self.pause_t0
                self.next_due = now
                self.prev_person = False  # back at the wheel: a countdown again
                if self.pending is not None and self.pending.decision.expert_drives:
                    self._start_countdown(self.pending)
        elif name in ("mark_success", "mark_failed"):
            if self.first or self.over or self.retrain is not None:
                self._say("nothing to mark: no episode is running")
            else:
                self.mark = name
        elif name == "takeover":
            if self.method != "hg_dagger":
                self._say(f"takeover is HG-DAgger's key; with {METHOD_NAMES[self.method]} the gate calls you")
            elif self.cfg.expert == "oracle":
                self._say("takeover: the oracle's simulated human decides (--expert oracle)")
            elif self.gate.initial:
                self._say("takeover: during D0 you drive every frame")
            else:
                self.takeover = not self.takeover

    # --- one tick ------------------------------------------------------------------------
    def tick(self) -> bool:
        """Handle the events, then do one step of the loop. Returns ``self.running``."""
        pygame = pygame_module()
        for name in self.input.handle(pygame.event.get()):
            self._command(name)
        if self.stopping and self.retrain is None:
            if not self.over:
                self.save("quit")
            self.running = False
            return False
        if self.retrain is not None:
            self._poll_retrain()
            self._draw(force=True)
            return self.running
        if self.over:
            if not self._stay_open():
                self.running = False
                return False
            self._draw()
            self.clock.sleep_until(self.clock.now() + 1.0 / self.cfg.fps)
            return True
        if self.paused:
            self._draw()
            self.clock.sleep_until(self.clock.now() + 1.0 / self.cfg.fps)
            return True
        if self.pending is None:
            if self.gate.quota_filled:
                self._start_retrain()
                self._draw(force=True)
                return True
            self._begin_frame()
        p = self.pending
        if p.countdown_end is not None:
            now = self.clock.now()
            if now < p.countdown_end:
                self._draw()
                self.clock.sleep_until(min(p.countdown_end, now + 1.0 / self.cfg.fps))
                return True
            p.countdown_end = None
            self.next_due = self.clock.now()
        self._finish_frame()
        self._draw()
        self.clock.sleep_until(self.next_due)
        return self.running

    def run(self) -> int:
        """Loop until the session ends or the person quits. Ctrl-C and SIGTERM quit the same
        way as Escape: the session is saved first (after a running retrain)."""
        import signal

        def stop(signum, frame):
            self.stopping = True
        old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            while self.running:
                self.tick()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.close()
        return 0

    def close(self) -> None:
        self._executor.shutdown(wait=True)

    def _stay_open(self) -> bool:
        if self.cfg.stay_open is not None:
            return self.cfg.stay_open
        return self.cfg.expert == "keyboard"

    # --- a frame -------------------------------------------------------------------------
    def _begin_frame(self) -> None:
        gate, initial = self.gate, self.gate.initial
        kw = {}
        if self.method == "hg_dagger" and not initial:
            kw = {"intervene": self.takeover} if self.person_gate else {"risk": self.look.risk}
        pre = gate.state
        d = gate.observe(self.look.obs, first=self.first, **kw)
        self.pending = p = Pending(d, pre)
        # the person is called (RND-DAgger's gate, D0's start, back from a pause or a
        # resume): a countdown first; HG-DAgger's person (or simulated human) chose it
        called = initial or self.method != "hg_dagger"
        if d.expert_drives and not self.prev_person and called and self.cfg.countdown > 0:
            self._start_countdown(p)

    def _start_countdown(self, p: Pending) -> None:
        now = self.clock.now()
        p.countdown_end = now + self.cfg.countdown
        p.countdown_s += self.cfg.countdown
        self.beeper.beep()

    def _finish_frame(self) -> None:
        p, gate, cfg = self.pending, self.gate, self.cfg
        d = p.decision
        now = self.clock.now()
        late = max(0.0, now - self.next_due)
        person = bool(d.expert_drives)
        teleop = self.person_action() if person else None
        action = teleop if person else np.asarray(d.action, np.float32)
        labelled = False
        if d.label:
            labelled = gate.record(self.look.obs, teleop if person else self.look.oracle)
        frame_pace = pace(self.method, person, gate.initial)
        dt = frame_seconds(frame_pace, cfg.speedup)
        # A fixed cadence: the next frame is due dt after this one was due, so the work
        # between two frames (the gate's call, the env step, a redraw) does not stretch every
        # frame. A frame more than a whole frame late restarts the cadence from now (no burst
        # of catch-up frames); that slip is the only time the computer adds to the session.
        slip = late if late > dt else 0.0
        obs_look = self.look
        self.env_state, self.look = self.game.step(self.env_state, action)
        self.episode_return += self.look.reward
        rec = {
            "frame": self.frame, "round": self.round_index, "episode": self.episode, "t": self.episode_t,
            "driver": "person" if person else "policy", "is_intervention": person, "labelled": labelled,
            "teleop_action": teleop, "action": action, "learner_action": np.asarray(d.action, np.float32),
            "measure": d.measure, "threshold": d.threshold, "alarm": d.alarm, "nonfinite": d.nonfinite,
            "risk": obs_look.risk, "pos": obs_look.pos, "pace": frame_pace, "wall_s": dt,
            "late_s": late, "slip_s": slip, "countdown_s": p.countdown_s, "t_s": now,
            "reward": self.look.reward, "done": self.look.done, "success": self.look.success, "outcome": None,
        }
        self.totals["late_s"] += slip
        self.totals["countdown_s"] += p.countdown_s
        if person:  # the frame took its pace's time, and what the computer made the cadence slip
            self.totals["drive_s"] += dt + slip
        if person or self.method == "hg_dagger" or gate.initial:
            self.totals["watch_s"] += dt + slip + p.countdown_s
        else:
            self.totals["watch_s"] += p.countdown_s
        self.prev_person = person
        self.last_decision = d
        self.pending = None
        self.frame += 1
        self.episode_t += 1
        self.first = False
        self.next_due = (now if slip else self.next_due) + dt
        self._frame_times.append(time.perf_counter())
        self.chart.append(self._chart_point(rec))
        self.trail.append((float(obs_look.pos[0]), float(obs_look.pos[1]), person))
        outcome = None
        if self.mark is not None:
            outcome = {"mark_success": "marked_success", "mark_failed": "marked_failed"}[self.mark]
            self.mark = None
        elif self.look.done:
            outcome = "success" if self.look.success else "failed"
        if outcome is not None:
            rec["outcome"] = outcome
            self._end_episode(outcome)
        elif gate.quota_filled:
            rec["outcome"] = "cut"  # the round's quota is in: the next round starts afresh
            self._log_episode("cut")
        self.round_frames.append(rec)
        if cfg.autosave > 0 and self.clock.now() - self.last_save >= cfg.autosave and not gate.quota_filled:
            self.save("autosave")

    def _log_episode(self, outcome: str) -> None:
        self.episodes.append({"episode": self.episode, "round": self.round_index, "frames": self.episode_t,
                              "return": self.episode_return, "outcome": outcome})
        self.episode += 1

    def _end_episode(self, outcome: str) -> None:
        self.gate.end_episode()
        self._log_episode(outcome)
        self._reset_env()

    def _chart_point(self, rec: dict):
        if self.method == "hg_dagger":
            thr = float(self.hp_kwargs.get("hg_risk_threshold", 1.0))
            return (rec["risk"] if rec["round"] > 0 else math.nan, thr, rec["driver"] == "person")
        m = rec["measure"] if rec["measure"] is not None else math.nan
        t = rec["threshold"] if rec["threshold"] is not None else math.nan
        return (m, t, rec["driver"] == "person")

    # --- between rounds ------------------------------------------------------------------
    def _start_retrain(self) -> None:
        idx = self.round_index
        write_jsonl(round_file(self.cfg.out, idx), self.round_frames)
        kind = "initial" if self.gate.initial else "round"
        last = [r["seconds"] for r in self.retrains if r["kind"] == kind and r["in_process"]]
        estimate = last[-1] if kind in self._compiled and last else None
        self._say(f"round {idx} closed ({self.gate.round_labels} labels): retraining")
        self.retrain = Retrain(kind, idx, time.perf_counter(), estimate,
                               self._executor.submit(self._retrain_job))

    def _retrain_job(self):
        """In the worker thread: the fit (``HostGate.end_round``), then the policy's
        evaluation on the session's own vectorised episodes."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = self.gate.end_round()
        if self._evaluate is not None:
            s = self.gate.state
            key = jax.random.fold_in(self.k_eval, int(m.iteration))
            tp, bad = jax.device_get(self._evaluate.result()(s.policy.params, s.rnd, s.stats, s.thresholds, key))
            m = m.replace(task_performance=np.float32(tp), nonfinite_returns=np.int32(bad))
        return m, [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]

    def _poll_retrain(self) -> None:
        r = self.retrain
        done, _ = concurrent.futures.wait([r.future], timeout=1.0 / self.cfg.fps)
        if not done:
            return
        m, msgs = r.future.result()
        secs = time.perf_counter() - r.t0
        self.retrains.append({"round": r.round_index, "kind": r.kind, "seconds": secs,
                              "compiled_here": r.kind not in self._compiled, "in_process": True})
        self._compiled.add(r.kind)
        self.totals["retrain_s"] += secs
        if self.clock.virtual:  # what the real clock would have shown: the wait for the fit
            self.clock.sleep_until(self.clock.now() + secs)
        for msg in msgs:
            self.warnings.append(msg)
            self._say(msg)
        self.iterations.append(self._row(m))
        self.retrain = None
        self.round_frames = []
        self.chart.clear()
        self._reset_env()
        self.prev_person = False
        self.takeover = False
        self.next_due = self.clock.now()
        self.over = self.gate.finished
        tp = float(m.task_performance)
        perf = f"the policy's {self.scfg.task_metric} alone: {tp:.3f}" if self._evaluate else "not evaluated"
        self._say(f"round {r.round_index}: retrained in {secs:.1f} s; {perf}; D = {int(m.dataset_size)}")
        self.save("round")
        self.write_metrics()
        if self.over:
            self._finish()

    def _row(self, m) -> dict:
        """The round's metrics (``gate_server.metrics_to_json``: what every host-side command
        writes) and the person's time so far."""
        from rnd_dagger_jax.gate_server import metrics_to_json
        return {**metrics_to_json(m), "person_drive_s": round(self.totals["drive_s"], 6),
                "person_watch_s": round(self.totals["watch_s"], 6)}

    def _finish(self) -> None:
        paths = figures.write_figures(self.cfg.out)
        t = self.totals
        self._say(f"session over: D = {self.gate.dataset_size}, you drove {_fmt_time(t['drive_s'])} and "
                  f"watched {_fmt_time(t['watch_s'])}; metrics.json and {', '.join(p.name for p in paths)} "
                  f"in {self.cfg.out}")

    # --- files ---------------------------------------------------------------------------
    def _app_state(self) -> dict:
        return {"format": FORMAT, "frame": self.frame, "episode": self.episode, "episode_t": self.episode_t,
                "episode_return": self.episode_return, "first": self.first, "takeover": self.takeover,
                "key": np.asarray(jax.random.key_data(self.key)).tolist(), "clock_s": self.clock.now(),
                "totals": self.totals, "iterations": self.iterations, "episodes": self.episodes,
                "warnings": self.warnings, "retrains": self.retrains}

    def save(self, reason: str):
        """Checkpoint everything now (see the module docstring)."""
        if self.pending is not None:  # mid-frame: the frame will be decided again on resume
            self.gate.state = self.pending.pre_state
            self.pending = None
        state = self._app_state()

        def write(folder: pathlib.Path):
            self.gate.save(folder / "gate.npz")
            leaves = jax.tree.leaves(self.env_state)
            np.savez(folder / "env.npz", **{f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)})
            write_json(folder / "app.json", state)
            write_jsonl(folder / "open_frames.jsonl", self.round_frames)
        folder = self.checkpoints.save(write, {"reason": reason, "frame": self.frame, "round": self.round_index})
        self.last_save = self.clock.now()
        if reason == "round":
            self._say(f"saved after round {self.iterations[-1]['iteration']}: D = {self.gate.dataset_size}")
        elif reason != "autosave":
            self._say(f"saved ({reason}): round {self.round_index}, frame {self.frame}, "
                      f"D = {self.gate.dataset_size}")
        return folder

    def _restore(self) -> bool:
        folder = self.checkpoints.latest()
        if folder is None:
            self._say("--resume: no checkpoint yet; starting from the beginning")
            return False
        self.gate.load(folder / "gate.npz")
        treedef = jax.tree.structure(self.game.state_template())
        with np.load(folder / "env.npz") as z:
            leaves = [jax.numpy.asarray(z[f"leaf_{i:04d}"]) for i in range(treedef.num_leaves)]
        self.env_state, self.look = self.game.look(jax.tree.unflatten(treedef, leaves))
        a = json.loads((folder / "app.json").read_text())
        if a.get("format") != FORMAT:
            raise ValueError(f"--resume: {folder} has format {a.get('format')!r}; this program reads {FORMAT}")
        self.frame, self.episode, self.episode_t = a["frame"], a["episode"], a["episode_t"]
        self.episode_return, self.first, self.takeover = a["episode_return"], a["first"], a["takeover"]
        self.key = jax.random.wrap_key_data(np.asarray(a["key"], np.uint32))
        self.clock_s, self.totals = a["clock_s"], a["totals"]
        self.iterations, self.episodes, self.warnings = a["iterations"], a["episodes"], a["warnings"]
        self.retrains = [{**r, "in_process": False} for r in a["retrains"]]
        self.round_frames = read_jsonl(folder / "open_frames.jsonl")
        for f in (self.cfg.out / "frames").glob("round_*.jsonl"):  # a round closed after this checkpoint
            if int(f.stem.split("_")[1]) >= self.round_index:
                f.unlink()
        return True

    def write_metrics(self) -> pathlib.Path:
        """``metrics.json``: the benchmark's schema (``config``, ``iterations`` with one seed)
        and this session's ``play`` block (wall-clock figures, files)."""
        from experiments.runner import host_results
        cfg, t = self.cfg, self.totals
        res = host_results.result(cfg.env, cfg.method, cfg.preset, cfg.seed, self.scfg, self.hp_kwargs,
                                  self.not_table4, self.iterations, self.clock.now(), warnings=self.warnings)
        for row, r in zip(res["iterations"], self.iterations):
            row["person_drive_s"], row["person_watch_s"] = [r["person_drive_s"]], [r["person_watch_s"]]
        res.update({
            "play": {
                "expert": cfg.expert, "clock": "virtual" if self.clock.virtual else "real",
                "speedup": cfg.speedup, "countdown_s": cfg.countdown, "evaluated": self._evaluate is not None,
                "finished": self.gate.finished, "frames": self.frame, "rounds_closed": len(self.iterations),
                "person_drive_s": round(t["drive_s"], 6), "person_watch_s": round(t["watch_s"], 6),
                "countdowns_s": round(t["countdown_s"], 6), "paused_s": round(t["paused_s"], 6),
                "retrain_wait_s": round(t["retrain_s"], 6), "late_s": round(t["late_s"], 6),
                "retrains": self.retrains, "episodes": self.episodes,
                "frame_records": [str(round_file(cfg.out, i).relative_to(cfg.out))
                                  for i in range(len(self.iterations))],
                "what": "person_drive_s: wall time of the frames the person drove (wall_s, plus slip_s where a "
                        "frame ran more than a whole frame late and the cadence restarted); "
                        "person_watch_s: the time the person had to look at the game (HG-DAgger and D0: "
                        "every frame; RND-DAgger: the frames driven and the countdowns before them); "
                        "frame records: one JSON line per frame",
            },
        })
        return write_json(cfg.out / "metrics.json", res)

    # --- the picture ---------------------------------------------------------------------
    def scene(self) -> Scene:
        cfg, gate, t = self.cfg, self.gate, self.totals
        now = self.clock.now()
        title = f"{METHOD_NAMES[cfg.method]} on {ENV_NAMES[cfg.env]} ({cfg.expert})"
        p = self.pending
        person_now = (p.decision.expert_drives if p is not None else
                      bool(self.last_decision and self.last_decision.expert_drives))
        progress = None
        if self.over:
            mode, banner = "over", "SESSION OVER"
        elif self.retrain is not None:
            mode, banner = "retrain", "RETRAINING"
            r = self.retrain
            el = time.perf_counter() - r.t0
            if r.estimate_s is None:
                progress = (None, f"round {r.round_index}: fit + evaluation, compiling... {el:.1f} s")
            else:
                progress = (el / max(r.estimate_s, 1e-6), f"round {r.round_index}: {el:.1f} s of "
                            f"~{r.estimate_s:.1f} s (estimate: the last retrain)")
        elif self.paused:
            mode, banner = "paused", "PAUSED"
        elif p is not None and p.countdown_end is not None:
            left = math.ceil(max(p.countdown_end - now, 0.0) * 10 - 1e-9) / 10  # never 0.0 while it waits
            mode, banner = "countdown", f"YOU DRIVE IN {left:.1f} s"
        elif person_now:
            mode, banner = "person", "YOU DRIVE" + (" (D0)" if gate.initial else "")
        else:
            mode = "policy"
            banner = "POLICY (you watch)" if cfg.method == "hg_dagger" else f"POLICY x{cfg.speedup:g}"
        c = jax.device_get(gate.state.counters)
        lines = []
        if gate.initial:
            lines.append(f"D0: you drive every frame ({self.sizes.initial_labels} labels)")
        else:
            lines.append(f"Round {self.round_index} of {self.sizes.rounds}")
        lines.append(f"Labels {gate.round_labels} / {gate.quota} this round, D = {gate.dataset_size}")
        lines.append(f"Context switches {int(c.context_switches)}, frames driven {int(c.expert_frames)}")
        lines.append(f"Time driven {_fmt_time(t['drive_s'])}, watched {_fmt_time(t['watch_s'])}")
        marked = sum(e["outcome"].startswith("marked") for e in self.episodes)
        wins = sum(e["outcome"] in ("success", "marked_success") for e in self.episodes)
        lines.append(f"Episodes {len(self.episodes)} ({wins} successful, {marked} marked)")
        tp = self.iterations[-1]["task_performance"] if self.iterations else None
        if tp is not None and math.isfinite(tp):
            last = self.iterations[-1]
            lines.append(f"Policy alone: {self.scfg.task_metric} {tp:.2f} "
                         f"(after round {last['iteration']})")
        ft = self._frame_times
        rate = (len(ft) - 1) / (ft[-1] - ft[0]) if len(ft) > 1 and ft[-1] > ft[0] else 0.0
        clock = "virtual clock" if self.clock.virtual else f"{rate / 10.0:.1f}x real time"
        lines.append(f"Frame {self.frame}, {clock}")
        if cfg.method == "hg_dagger":
            thr = float(self.hp_kwargs.get("hg_risk_threshold", 1.0))
            cur = self.chart[-1][0] if self.chart else math.nan
            label = f"env risk {cur:.2f} vs {thr:g} (the simulated human's cue)"
        else:
            cur = self.chart[-1] if self.chart else (math.nan, math.nan, False)
            w = int(np.asarray(self.gate.hp.min_expert_time))
            label = f"RND error {cur[0]:.3g} vs lambda {cur[1]:.3g}, W = {w}"
        chart = tuple(np.array([pt[i] for pt in self.chart], np.float64) for i in range(3)) if self.chart \
            else (np.zeros(0), np.zeros(0), np.zeros(0))
        b = self.bindings
        drive = ", ".join(f"{n.replace('_', ' ')} {b.help(n)}" for n in b.names if n not in
                          ("takeover", "pause", "mark_success", "mark_failed", "quit"))
        cmds = f"{b.help('pause')} pause, {b.help('mark_success')} success, {b.help('mark_failed')} failed, " \
               f"{b.help('quit')} save+quit"
        if cfg.method == "hg_dagger":
            cmds = f"{b.help('takeover')} take over/hand back, " + cmds
        return Scene(title=title, mode=mode, banner=banner, pos=self.look.pos, heading=self.look.heading,
                     goal=self.look.goal if cfg.env == "maze" else None, trail=list(self.trail), chart=chart,
                     chart_label=label, lines=lines, progress=progress, messages=list(self.messages)[-3:],
                     help=[drive, cmds], clock_s=time.perf_counter())

    def _draw(self, force: bool = False) -> None:
        now = self.clock.now()
        if not force and now - self.last_draw < 1.0 / self.cfg.fps:
            return
        self.last_draw = now
        self.view.draw(self.scene())
        self.view.flip()

    def screenshot(self, path) -> pathlib.Path:
        self.view.draw(self.scene())
        self.view.save(path)
        return pathlib.Path(path)
