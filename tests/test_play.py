"""Play the expert (``python -m experiments.play``): the interactive loop driven headless
(SDL's dummy video and audio drivers) with key events posted as a keyboard would post
them, on a virtual clock that sleeps no time but keeps the real clock's account.

The scripted person holds, before every tick, the keys of the oracle's action in the frame
on the screen (KEYDOWN / KEYUP events through ``pygame.event.post``), so it drives well
enough for the gate to hand control back and forth, and every label it gives is a key
press the test knows.
"""

import json
import os
import shutil

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pygame  # noqa: E402
import pytest  # noqa: E402

from experiments import play  # noqa: E402
from experiments.runner.play import clock as clock_lib  # noqa: E402
from experiments.runner.play import controls, records, sound  # noqa: E402
from experiments.runner.play.app import PlayApp, PlayConfig  # noqa: E402
from experiments.runner.play.clock import VirtualClock  # noqa: E402
from experiments.runner.play.view import COLOURS, WINDOW, MazeMap, Scene, View  # noqa: E402

N0, T = 50, 60  # D0's labels, a round's
W = 6  # the minimal expert time of these sessions: W calm frames hand control back
SPEEDUP = 20.0
COUNTDOWN = 1.5
BANNER_PIXEL = (WINDOW[0] - 30, 50)  # inside the banner, right of its text
SMALL = dict(bc_updates=300, rnd_updates=100, policy_hidden=(32, 32), n_eval_episodes=2, eval_steps=60)


def settings(out, **kw):
    base = dict(env="racecar", method="rnd_dagger", expert="keyboard", preset="tiny", rounds=2, labels=T,
                initial_labels=N0, speedup=SPEEDUP, countdown=COUNTDOWN, seed=0, out=out, autosave=0, fps=10,
                stay_open=False, session_overrides=dict(SMALL),
                hyper_overrides=dict(min_expert_time=W, lambda_factor=1.5))
    base.update(kw)
    return PlayConfig(**base)


class Log:
    def __init__(self):
        self.lines = []

    def write(self, s):
        self.lines += [x for x in s.splitlines() if x]

    def flush(self):
        pass


class Person:
    """At the keyboard: holds the oracle's keys for the frame on the screen, and notes the
    keys held when each frame was taken (``held[frame]``)."""

    def __init__(self):
        self.held = {}

    def sync(self, app):
        names = controls.ENV_ACTIONS[app.cfg.env]
        want = {n for n, v in zip(names, app.look.oracle) if v > 0.5}
        now = {app.bindings.keys[k] for k in app.input.held}
        for n in sorted(want - now):
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=app.input.key_of(n), mod=0, unicode="",
                                                 scancode=0))
        for n in sorted(now - want):
            pygame.event.post(pygame.event.Event(pygame.KEYUP, key=app.input.key_of(n), mod=0, unicode="",
                                                 scancode=0))
        return frozenset(want)

    def drive(self, app, until, max_ticks=40000):
        for _ in range(max_ticks):
            if until(app):
                return
            assert app.running, "the session ended first"
            frame = app.frame
            want = self.sync(app)
            app.tick()
            if app.frame == frame + 1:
                self.held[frame] = want
        raise AssertionError("the loop did not get there")


def post_key(app, name):
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=app.input.key_of(name), mod=0, unicode="", scancode=0))


def frames_of(out):
    rows = []
    for f in records.frame_files(out):
        rows += records.read_jsonl(f)
    return rows


def runs(mask):
    """(start, end) of the maximal True runs of a bool list (end exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def leaves(state):
    return [np.asarray(jax.random.key_data(x) if jax.dtypes.issubdtype(np.asarray(x).dtype if isinstance(x, bool)
                       else x.dtype, jax.dtypes.prng_key) else x) for x in jax.tree.leaves(state)]


def test_the_gate_calls_the_keyboard_the_clock_slows_and_quit_resume_keep_everything(tmp_path):
    out = tmp_path / "play"
    log = Log()
    app = PlayApp(settings(out), clock=VirtualClock, stream=log)
    person = Person()
    person.sync(app)
    app.tick()
    # D0 starts: the person is called; the tick started the countdown and waited one picture (1/fps)
    assert app.scene().banner == f"YOU DRIVE IN {COUNTDOWN - 0.1:.1f} s"
    assert app.pending.countdown_end == pytest.approx(COUNTDOWN) and app.clock.now() == pytest.approx(0.1)
    shots = {}

    def mid_intervention(a):  # a frame of round 1 the person drives, called by the gate
        d = a.last_decision
        return a.round_index == 1 and a.pending is None and d is not None and d.expert_drives and \
            sum(r["driver"] == "person" for r in a.round_frames) > W + 3

    person.drive(app, mid_intervention)
    shot = app.screenshot(tmp_path / "play.png")
    shots["banner"] = pygame.image.load(str(shot)).get_at(BANNER_PIXEL)[:3]
    if os.environ.get("PLAY_SCREENSHOT"):  # the README's picture: PLAY_SCREENSHOT=docs/play.png
        shutil.copy(shot, os.environ["PLAY_SCREENSHOT"])
    assert pygame.image.load(str(shot)).get_size() == WINDOW
    assert tuple(shots["banner"]) == COLOURS["person"]

    # round 2: quit (Escape) on a frame the policy drives, at a frame boundary
    person.drive(app, lambda a: a.round_index == 2 and a.frame >= 3 and len(a.round_frames) >= 40
                 and a.pending is None and not a.last_decision.expert_drives)
    quit_frame, quit_size = app.frame, app.gate.dataset_size
    post_key(app, "quit")
    app.tick()
    assert not app.running
    assert log.lines[-1] == f"play: saved (quit): round 2, frame {quit_frame}, D = {quit_size}"
    killed = tmp_path / "killed"
    shutil.copytree(out, killed)  # the folder as the quit left it
    saved_state = leaves(app.gate.state)
    saved_env = leaves(app.env_state)
    saved_frames = [dict(r) for r in app.round_frames]

    # the same process goes on as if it had not quit: the reference
    app.running, app.stopping = True, False
    person.drive(app, lambda a: a.over)
    reference = frames_of(out)
    ref_metrics = json.loads((out / "metrics.json").read_text())
    ref_state = leaves(app.gate.state)
    app.close()

    # --- what the uninterrupted session did ------------------------------------------------
    assert app.gate.finished and app.gate.dataset_size == N0 + 2 * T
    assert [int(m["dataset_size"][0]) for m in ref_metrics["iterations"]] == [N0, N0 + T, N0 + 2 * T]
    d0 = [r for r in reference if r["round"] == 0]
    later = [r for r in reference if r["round"] > 0]
    assert len(d0) == N0 and all(r["driver"] == "person" and r["labelled"] and r["pace"] == "real" for r in d0)
    # the clock: real time (0.1 s a decision) exactly while the person drives, 20x otherwise
    for r in reference:
        person_drove = r["driver"] == "person"
        assert r["pace"] == ("real" if person_drove else "fast")
        assert r["wall_s"] == pytest.approx(0.1 if person_drove else 0.1 / SPEEDUP)
        assert r["is_intervention"] == person_drove and (r["teleop_action"] is not None) == person_drove
    for rnd in (0, 1, 2):
        rows = [r for r in reference if r["round"] == rnd]
        t = np.array([r["t_s"] for r in rows])
        step = np.array([r["wall_s"] for r in rows[:-1]]) + np.array([r["countdown_s"] for r in rows[1:]])
        np.testing.assert_allclose(np.diff(t), step, atol=1e-9)  # the session clock is these frames' account
    fast = sum(r["pace"] == "fast" for r in later)
    assert fast > 50 and sum(r["pace"] == "real" for r in later) >= 2 * (W + 1)

    # the gate: the person is called when the measure fires, and gets the policy back after W calm frames
    switches = 0
    episodes = {}
    for r in later:
        episodes.setdefault((r["round"], r["episode"]), []).append(r)
    for rows in episodes.values():
        calm = [r["measure"] <= r["threshold"] for r in rows]
        for r, c in zip(rows, calm):
            if r["driver"] == "policy":
                assert c and not r["alarm"]  # the policy drives only calm frames
        for s, e in runs([r["driver"] == "person" for r in rows]):
            switches += 1
            assert rows[s]["alarm"] and rows[s]["measure"] > rows[s]["threshold"]
            assert rows[s]["countdown_s"] == COUNTDOWN  # a countdown (and the beep) before it
            assert all(rows[i]["countdown_s"] == 0.0 for i in range(s + 1, e))
            if e < len(rows):  # handed back: the last W frames calm, the one before them not
                assert e - W - 1 >= s and all(calm[e - W:e]) and not calm[e - W - 1], (s, e)
            streak = 0
            for i in range(s, e - 1):  # never W calm frames before a calm one within the run
                streak = streak + 1 if calm[i] else 0
                assert not (streak >= W and calm[i + 1]), (s, e, i)
    assert switches >= 2
    assert ref_metrics["iterations"][-1]["context_switches"] == [switches]
    person_later = sum(r["driver"] == "person" for r in later)
    assert ref_metrics["iterations"][-1]["expert_frames"] == [person_later]
    assert ref_metrics["play"]["person_drive_s"] == pytest.approx(0.1 * (N0 + person_later))
    assert ref_metrics["play"]["person_watch_s"] == pytest.approx(
        0.1 * (N0 + person_later) + sum(r["countdown_s"] for r in reference))

    # the keys pressed reach the dataset as the labels, in order
    buf = jax.device_get(app.gate.state.buffer)
    labelled = [r for r in reference if r["labelled"]]
    assert len(labelled) == int(buf.count) == N0 + 2 * T
    keys = np.array([controls.action_vector("racecar", person.held[r["frame"]]) for r in labelled])
    np.testing.assert_array_equal(np.asarray(buf.action[:N0 + 2 * T]), keys)
    np.testing.assert_array_equal(keys, np.array([r["teleop_action"] for r in labelled], np.float32))
    assert keys[:, 0].sum() > 20 and (keys[:, 2].sum() + keys[:, 3].sum()) > 5  # throttle and steering

    # --- --resume from the quit: everything kept, and it goes on identically -----------------
    log2 = Log()
    # a new app on the folder (it takes the first one's compiled pieces; all state from the files)
    app2 = PlayApp(settings(killed, resume=True), clock=VirtualClock, stream=log2, reuse=app)
    assert log2.lines[-1] == f"play: resumed session in {killed}"
    assert app2.frame == quit_frame and app2.gate.dataset_size == quit_size
    for a, b in zip(leaves(app2.gate.state), saved_state):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(leaves(app2.env_state), saved_env):
        np.testing.assert_array_equal(a, b)
    assert records.plain(app2.round_frames) == records.plain(saved_frames)
    assert [f.name for f in records.frame_files(killed)] == ["round_00.jsonl", "round_01.jsonl"]
    person.drive(app2, lambda a: a.over)
    app2.close()
    resumed = frames_of(killed)
    assert len(resumed) == len(reference)
    assert resumed == reference  # every frame: who drove, the labels, the measures, the clock
    for a, b in zip(leaves(app2.gate.state), ref_state):
        np.testing.assert_array_equal(a, b)
    m2 = json.loads((killed / "metrics.json").read_text())
    assert m2["iterations"] == ref_metrics["iterations"]
    assert m2["play"]["person_drive_s"] == ref_metrics["play"]["person_drive_s"]
    assert m2["play"]["finished"] and m2["seeds"] == 1 and m2["method"] == "rnd_dagger"
    for name in ("person_time.png", "performance_vs_dataset.png"):
        assert (killed / name).stat().st_size > 10_000
    with pytest.raises(ValueError, match=r"--resume: the session in --out .* is finished; choose another --out"):
        PlayApp(settings(killed, resume=True), clock=VirtualClock, stream=Log(), reuse=app)


def test_hg_dagger_the_person_takes_over_and_hands_back_with_a_key(tmp_path):
    log = Log()
    app = PlayApp(settings(tmp_path / "hg", method="hg_dagger", initial_labels=20, labels=400, evaluate=False,
                           session_overrides={**SMALL, "bc_updates": 50, "rnd_updates": 10}),
                  clock=VirtualClock, stream=log)
    person = Person()
    post_key(app, "takeover")
    app.tick()
    assert log.lines[-1] == "play: takeover: during D0 you drive every frame"
    person.drive(app, lambda a: a.round_index == 1 and a.retrain is None)
    start = app.frame
    # the person takes over for frames start+10 .. start+24 (SPACE twice), then watches
    person.drive(app, lambda a: a.frame == start + 10)
    post_key(app, "takeover")
    person.drive(app, lambda a: a.frame == start + 25)
    post_key(app, "takeover")
    person.drive(app, lambda a: a.frame == start + 40)
    rows = app.round_frames
    assert [r["driver"] == "person" for r in rows] == [10 <= i < 25 for i in range(40)]
    assert all(r["pace"] == "real" and r["wall_s"] == pytest.approx(0.1) for r in rows)  # watched: real time
    assert all(r["countdown_s"] == 0.0 for r in rows)  # the person chose it: no countdown
    assert app.gate.round_labels == 15
    buf = jax.device_get(app.gate.state.buffer)
    keys = np.array([controls.action_vector("racecar", person.held[r["frame"]]) for r in rows if r["labelled"]])
    np.testing.assert_array_equal(np.asarray(buf.action[20:35]), keys)
    c = jax.device_get(app.gate.state.counters)
    assert int(c.context_switches) == 1 and int(c.watched_frames) == 40  # HG-DAgger: every frame watched
    assert app.totals["watch_s"] == pytest.approx(0.1 * (20 + 40) + COUNTDOWN)
    assert app.totals["drive_s"] == pytest.approx(0.1 * (20 + 15))
    post_key(app, "mark_failed")  # ends the episode now, marked
    app.tick()
    assert app.episodes[-1]["outcome"] == "marked_failed" and app.round_frames[-1]["outcome"] == "marked_failed"
    post_key(app, "pause")
    frame = app.frame
    for _ in range(5):
        app.tick()
    assert app.frame == frame and app.scene().banner == "PAUSED"
    app.close()


class BusyClock(VirtualClock):
    """A virtual clock on a computer that needs ``work`` seconds after each wait (the next
    frame's gate call, env step and redraw) before the frame is taken."""

    work = 0.0

    def sleep_until(self, t):
        super().sleep_until(t)
        self._now += self.work


@pytest.mark.parametrize("work", [0.003, 0.008])
def test_frames_keep_a_fixed_cadence_and_only_a_slip_costs_time(tmp_path, work):
    # 20x is 5 ms a frame: 3 ms of work a frame fits in it, 8 ms does not (but fits a person's 100 ms)
    app = PlayApp(settings(tmp_path / "p", expert="oracle", rounds=1, evaluate=False,
                           session_overrides={**SMALL, "bc_updates": 50, "rnd_updates": 10}),
                  clock=type("Busy", (BusyClock,), {"work": work}), stream=Log())
    while app.running and not (app.round_index == 1 and app.retrain is not None):
        app.tick()
    every = list({r["frame"]: r for r in frames_of(tmp_path / "p") + app.round_frames}.values())
    rows = [r for r in every if r["round"] == 1]
    assert sum(r["pace"] == "fast" for r in rows) > 20 and sum(r["pace"] == "real" for r in rows) > 5
    steady = 0
    for a, b in zip(rows, rows[1:]):
        fits = a["wall_s"] > work
        assert a["slip_s"] == (0.0 if fits else pytest.approx(a["late_s"]))
        if b["countdown_s"] == 0 and a["late_s"] == pytest.approx(work) and b["late_s"] == pytest.approx(work):
            # each frame is due its pace's time after the last was due, however long the work:
            # only a frame that runs a whole frame late moves the cadence, by its lateness
            assert b["t_s"] - a["t_s"] == pytest.approx(a["wall_s"] + (0.0 if fits else work), abs=1e-9)
            steady += 1
    assert steady > 20
    person = [r for r in rows if r["driver"] == "person"]  # charged its 0.1 s, never the computer's work
    assert person and all(r["slip_s"] == 0.0 for r in person)
    assert app.totals["late_s"] == pytest.approx(sum(r["slip_s"] for r in every))
    assert (app.totals["late_s"] > 0) == (work > 0.1 / SPEEDUP)
    app.close()


# --- the pieces, without a session -----------------------------------------------------------
def test_keys_map_to_the_envs_actions():
    np.testing.assert_array_equal(controls.action_vector("racecar", frozenset({"forward", "left"})), [1, 0, 1, 0])
    np.testing.assert_array_equal(controls.action_vector("maze", frozenset({"backward", "strafe_right", "turn_left"})),
                                  [0, 1, 0, 1, 1.0])
    np.testing.assert_array_equal(controls.action_vector("maze", frozenset({"turn_left", "turn_right"}), 0.4),
                                  np.array([0, 0, 0, 0, 0.4], np.float32))
    pad = controls.Gamepad()
    assert pad.pressed("racecar", {1: -0.9, 0: 0.7}, (0, 0)) == (frozenset({"forward", "right"}), 0.0)
    assert pad.pressed("maze", {2: 0.8}, (-1, 0)) == (frozenset({"strafe_left"}), -0.8)
    with pytest.raises(ValueError, match=r"env 'chess' is invalid; allowed: racecar, maze"):
        controls.action_vector("chess", frozenset())


def test_the_key_file_is_checked(tmp_path):
    b = controls.load_bindings("maze")
    assert b.keys[pygame.K_q] == "turn_left" and b.commands[pygame.K_ESCAPE] == "quit"
    text = controls.DEFAULT_KEYS.read_text()
    bad = tmp_path / "keys.toml"
    bad.write_text(text.replace('left = ["left", "a"]', 'left = ["leftt", "a"]', 1))
    with pytest.raises(ValueError, match=r"\[racecar\] left: unknown key name 'leftt'; allowed: pygame's key names"):
        controls.load_bindings("racecar", bad)
    bad.write_text(text.replace('pause = ["p"]', 'pause = ["w"]'))
    with pytest.raises(ValueError, match=r"\[commands\] pause: key 'w' is bound twice \(also to \[racecar\] forward\)"):
        controls.load_bindings("racecar", bad)
    bad.write_text(text.replace("[maze]", "[mazes]"))
    with pytest.raises(ValueError, match=r"unknown table \[mazes\]; allowed: racecar, maze, commands, gamepad"):
        controls.load_bindings("racecar", bad)


def test_input_follows_the_events():
    pygame.display.init()
    inp = controls.Input(controls.load_bindings("racecar"))
    ev = pygame.event.Event
    fired = inp.handle([ev(pygame.KEYDOWN, key=pygame.K_UP), ev(pygame.KEYDOWN, key=pygame.K_a),
                        ev(pygame.KEYDOWN, key=pygame.K_p), ev(pygame.KEYUP, key=pygame.K_UP),
                        ev(pygame.JOYBUTTONDOWN, button=0, joy=0, instance_id=0), ev(pygame.QUIT)])
    assert fired == ["pause", "takeover", "quit"]
    np.testing.assert_array_equal(inp.action(), [0, 0, 1, 0])
    inp.handle([ev(pygame.WINDOWFOCUSLOST)])
    np.testing.assert_array_equal(inp.action(), [0, 0, 0, 0])


def test_the_clock_rule():
    assert clock_lib.pace("rnd_dagger", person_drives=False, initial=False) == "fast"
    assert clock_lib.pace("rnd_dagger", person_drives=True, initial=False) == "real"
    assert clock_lib.pace("rnd_dagger", person_drives=False, initial=True) == "real"
    assert clock_lib.pace("hg_dagger", person_drives=False, initial=False) == "real"
    assert clock_lib.frame_seconds("fast", 25.0) == pytest.approx(0.004)
    c = VirtualClock(offset=2.0)
    c.sleep_until(3.5)
    c.sleep_until(1.0)  # never back
    assert c.now() == 3.5 and c.virtual


def test_no_audio_is_reported_once(monkeypatch, capsys):
    monkeypatch.setattr(pygame.mixer, "get_init", lambda: None)

    def no_device(**kw):
        raise pygame.error("no audio device")
    monkeypatch.setattr(pygame.mixer, "init", no_device)
    b = sound.Beeper()
    assert not b.beep() and not b.beep()
    assert capsys.readouterr().err == (
        "play: no sound (pygame.mixer: no audio device); hand-overs are shown by the countdown and the colour\n")
    assert sound.tone(440.0, 0.1, 8000, 2).shape == (800, 2)


def test_bad_flags_exit_2_before_building(tmp_path, capsys):
    cases = [
        (["--env", "chess"], "error: --env 'chess' is invalid; allowed: racecar, maze"),
        (["--method", "dagger"], "error: --method 'dagger' is invalid; allowed: rnd_dagger, hg_dagger"),
        (["--speedup", "0.5"], "error: --speedup 0.5 is invalid; allowed: a number in [1, 100]"),
        (["--clock", "virtual"], "error: --clock virtual is invalid with --expert keyboard; allowed: --clock real "
                                 "(a person plays in real time), or --expert oracle"),
        (["--headless"], "error: --headless is invalid with --expert keyboard; allowed: --headless with "
                         "--expert oracle (a person needs the window)"),
        (["--rounds", "0"], "error: --rounds 0 is invalid; allowed: an int >= 1"),
        (["--resume", "--out", str(tmp_path / "none")],
         f"error: --resume: --out {tmp_path / 'none'} holds no play session to resume"),
    ]
    for argv, msg in cases:
        assert play.main(argv) == 2
        assert capsys.readouterr().err.strip() == msg
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    assert play.main(["--out", str(tmp_path / "other")]) == 2
    assert "is not empty and holds no play session" in capsys.readouterr().err


def test_a_checkpoint_cut_short_leaves_the_last_one_whole(tmp_path):
    ck = records.Checkpoints(tmp_path)
    first = ck.save(lambda f: (f / "a.json").write_text("1"), {"frame": 1})
    assert ck.latest() == first

    def dies(folder):
        (folder / "a.json").write_text("2")
        raise KeyboardInterrupt  # killed in the middle of the save
    with pytest.raises(KeyboardInterrupt):
        ck.save(dies, {"frame": 2})
    assert ck.latest() == first and (first / "a.json").read_text() == "1"
    second = ck.save(lambda f: (f / "a.json").write_text("3"), {"frame": 3})
    assert second.name == "ckpt-000002" and not first.exists() and not list(tmp_path.glob("*.part"))
    assert json.loads((tmp_path / "checkpoint.json").read_text()) == {"latest": "ckpt-000002", "frame": 3}


def test_the_maze_view_draws_the_agent_the_goal_and_the_banner(tmp_path):
    from experiments.runner.presets import _maze_env
    env = _maze_env()
    screen = pygame.Surface(WINDOW)
    view = View(MazeMap(env.walls_np, env.params.radius, env.params.success_radius), screen)
    scene = Scene(title="HG-DAgger on Maze (keyboard)", mode="countdown", banner="YOU DRIVE IN 1.5 s",
                  pos=np.array([1.5, 1.5]), heading=0.0, goal=np.array([15.5, 15.5]),
                  trail=[(1.2, 1.5, False), (1.5, 1.5, True)],
                  chart=(np.linspace(0, 2, 50), np.ones(50), np.arange(50) > 40), chart_label="env risk",
                  lines=["Round 1 of 2"], messages=["a message long enough to be wrapped over two lines of the panel"],
                  help=["forward up/w"])
    view.draw(scene)
    view.save(tmp_path / "maze.png")
    assert tuple(screen.get_at(BANNER_PIXEL))[:3] == COLOURS["countdown"]
    agent = view.map.f(1.5, 1.5)
    assert tuple(screen.get_at((agent[0] - 3, agent[1])))[:3] == COLOURS["countdown"]  # the agent wears the controller's colour
    goal = view.map.f(15.5, 15.5)
    ring = (goal[0] + int(env.params.success_radius * view.map.f.scale) - 1, goal[1])
    assert tuple(screen.get_at(ring))[:3] == (40, 160, 70)
