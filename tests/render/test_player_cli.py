"""The player's command line: key table, --keys syntax, [view] validation (no OpenGL needed)."""

import os

import pytest

from engine.cli import build_parser
from engine.errors import LawineError, SceneError
from engine.player import BINDINGS, Event, key_name, parse_events


def test_one_key_table_without_duplicates_lists_every_overlay():
    keys = [b.key for b in BINDINGS]
    assert len(keys) == len(set(keys))
    toggled = {b.action.split()[1] for b in BINDINGS if b.action.startswith("toggle ")}
    assert {f"F{i}" for i in range(1, 9)} <= set(keys)
    assert "debug" in toggled and len(toggled) == 9


def test_play_help_lists_every_binding(capsys):
    parser, _ = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["play", "--help"])
    text = capsys.readouterr().out
    for b in BINDINGS:
        assert f"  {b.label} " in text and b.help in text
        assert key_name(b.label) == b.key  # (the name shown is one --keys takes for that key)
    assert "orbit" in text and "zoom" in text and "--headless" in text


def test_key_names_normalise_to_pyglet_spelling():
    assert key_name("tab") == "TAB"
    assert key_name(".") == "PERIOD"
    assert key_name("Esc") == "ESCAPE"
    assert key_name("f3") == "F3"
    assert key_name("1") == "_1"  # pyglet's digit keys
    assert key_name("hash") == "POUND"  # a synonym: the name pyglet reports for that key


def test_every_key_name_is_spelt_as_pyglet_reports_its_key():
    import pyglet

    pyglet.options["headless"] = True
    from pyglet.window import key

    from engine.keys import known_key_names

    names = known_key_names()
    assert "F1" in names and "_1" in names and "SPACE" in names and not any(n.startswith("MOD_") for n in names)
    for name in names:
        assert key_name(name) == key.symbol_string(getattr(key, name)), name


def test_parse_events():
    events = parse_events("F1@10, Tab@2,drag:50:-5@3,rdrag:1:2@4,scroll:-2@5,.@6")
    assert events[0] == Event(2, "key", key="TAB")
    assert Event(3, "drag", dx=50.0, dy=-5.0) in events
    assert Event(4, "rdrag", dx=1.0, dy=2.0) in events
    assert Event(5, "scroll", dy=-2.0) in events
    assert Event(6, "key", key="PERIOD") in events
    assert [e.frame for e in events] == sorted(e.frame for e in events)
    assert parse_events("") == []


@pytest.mark.parametrize("bad", ["F1", "F1@x", "drag:1@3", "drag:a:b@3", "@4", "scroll:1:2@3", "drag:nan:0@1",
                                 "rdrag:inf:0@1", "scroll:nan@1", "drag:1e9:0@1", "F1@\u00b2", "F1@\u0663"])
def test_bad_events_are_one_clear_error(bad):
    with pytest.raises(LawineError, match="--keys"):
        parse_events(bad)


def test_view_table_is_validated_with_file_and_key(make_scene):
    with pytest.raises(SceneError) as err:
        make_scene(
            "[view]\npitch = 95.0\nzoom = 1\n[systems.gravity]\n"
            "[[entities]]\nparticles = { position = [[0.0, 0.0, 0.0]] }\n"
        )
    text = str(err.value)
    assert "view.pitch" in text and "view.zoom" in text and "scene.toml" in text


@pytest.mark.parametrize("sun", ["[0.0, 0.0, 0.0]", "[1e-320, 0.0, 0.0]", "[1e300, 1.0, 0.0]"])
def test_a_sun_that_is_no_direction_is_refused_by_the_scene_not_by_the_player(make_scene, sun):
    with pytest.raises(SceneError, match=r"view\.sun: expected a direction"):
        make_scene(f"[view]\nsun = {sun}\n[systems.gravity]\n[[entities]]\n"
                   "particles = { position = [[0.0, 0.0, 0.0]] }\n")


def test_the_first_framing_includes_what_emitters_will_still_release(make_scene):
    # a rate emitter far from the origin has released nothing yet: the camera's box must hold its region
    from engine.player import scene_bounds

    s = make_scene("""
[systems.emitter]
[[entities]]
name = "far"
emitter = { count = 100, rate = 10.0, box = { min = [100.0, 50.0, -1.0], max = [102.0, 52.0, 1.0] }, radius = 0.1 }
""")
    from components.emitter import Emitter

    lo, hi = scene_bounds(s)
    em = s.component("far", Emitter)
    assert em.emitted == 0
    assert (em.position - 0.1 >= lo).all() and (em.position + 0.1 <= hi).all()  # every sphere still to come
    assert lo[0] > 99.0  # (and nothing else: no default box about the origin)


def test_the_help_panel_goes_below_the_hud_when_the_window_is_too_narrow_for_both():
    from systems.hud import help_covers_hud, help_top

    assert help_top(1920, 1080, 600, 120, 400) == 1070  # side by side: both at the top
    top = help_top(960, 540, 640, 110, 390)  # 960 - 390 - 30 = 540 < 4 + 640 + 26: they would overlap
    assert top == 540 - 110 - 36  # under the HUD's panel, which ends 18 px below its text
    assert not help_covers_hud(960, 540, 640, 110, 390, 300)  # 394 - 300 - 8 >= 0: it fits below


def test_in_a_small_window_the_help_takes_the_huds_place_instead_of_running_off_the_bottom():
    from systems.hud import help_covers_hud, help_top

    # 400 x 300: below the HUD (text 110 px) the help (250 px) would end at 300 - 146 - 250 - 8 < 0
    assert help_top(400, 300, 380, 110, 330, 250) == 290
    assert help_covers_hud(400, 300, 380, 110, 330, 250)
    assert not help_covers_hud(1920, 1080, 600, 120, 400, 250)  # side by side: both shown


def test_a_display_is_one_whose_socket_is_there(monkeypatch, tmp_path):
    from engine.gl.context import display_status, has_display

    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    assert not has_display() and display_status() == "DISPLAY is not set"
    monkeypatch.setenv("DISPLAY", ":77")  # a display that is gone: no /tmp/.X11-unix/X77
    if not os.path.exists("/tmp/.X11-unix/X77"):
        assert not has_display() and "DISPLAY=:77: nothing answers at /tmp/.X11-unix/X77" in display_status()
    monkeypatch.setenv("DISPLAY", ":abc")  # names no display
    assert not has_display()
    monkeypatch.setenv("DISPLAY", "farhost:0")  # remote: cannot be told from here, so taken as it is
    assert has_display()
    monkeypatch.delenv("DISPLAY")
    # a Wayland compositor answering, but no X display: pyglet has no Wayland backend, so no display
    import socket

    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    monkeypatch.setenv("WAYLAND_DISPLAY", "wayland-9")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(tmp_path / "wayland-9"))
    server.listen(1)
    try:
        assert not has_display() and "a Wayland session needs XWayland" in display_status()
    finally:
        server.close()


def test_headless_flags_in_a_window_are_refused(tmp_path):
    from conftest import SCENES, run_lawine

    r = run_lawine("play", str(SCENES / "pile.toml"), "--frames", "3", "--keys", "F1@1", env={"DISPLAY": "farhost:0"})
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip() == ("lawine: error: --frames, --keys: for headless runs (add --headless); a window is "
                                "played by hand")


@pytest.mark.skipif(not os.sys.platform.startswith("linux"), reason="Linux's abstract socket namespace")
def test_an_x_display_on_the_abstract_socket_only_is_a_display(monkeypatch):
    """An X server that listens on the abstract socket only (a container without /tmp/.X11-unix) answers."""
    import socket

    from engine.gl.context import has_display

    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", ":91")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind("\0/tmp/.X11-unix/X91")
    server.listen(1)
    try:
        assert has_display()
    finally:
        server.close()
    assert not has_display()


def test_the_help_overlay_puts_the_input_first_in_every_row():
    from engine.player import BINDINGS
    from systems.hud import help_lines

    class Scene:
        key_bindings = {"W": "wind"}

    lines = help_lines(Scene())
    mouse = lines[lines.index("mouse") + 1:]
    assert [row.split()[0] for row in mouse] == ["left", "right", "shift", "wheel"]
    assert [row.split()[-1] for row in mouse] == ["orbit", "pan", "pan", "zoom"]
    assert lines[1].split()[0] == BINDINGS[0].key and lines[-len(mouse) - 2].split() == ["W", "toggle", "wind"]


def test_a_scene_key_on_a_digit_is_shown_as_the_digit():
    """pyglet names the digit keys _1 .. _9 (a scene's key = "1" is stored so): the help shows 1."""
    from systems.hud import help_lines

    class Scene:
        key_bindings = {"_1": "gravity", "W": "wind"}

    lines = help_lines(Scene())
    assert any(row.split() == ["1", "toggle", "gravity"] for row in lines), lines
    assert not any("_1" in row for row in lines)


def test_hud_numbers_have_si_prefixes_from_nano_to_exa_and_no_negative_zero():
    from systems.hud import _si

    assert _si(1051952.79e9, "J") == "1.05 PJ"  # (a DEM's potential energy: it stopped at G)
    assert _si(-0.0456, "J") == "-45.6 mJ" and _si(4.56e-6, "J") == "4.56 uJ"
    assert _si(-1e-20, "J") == "0 J" and _si(-0.0, "J") == "0 J"  # (a grain's energy: was "-0.0 J")
    assert _si(12.345, "J") == "12.3 J" and _si(2.0, "J") == "2.00 J"  # (three digits: the width stays)
    assert _si(999.96, "J") == "1.00 kJ" and _si(9.995e20, "J") == "1.00e+21 J"
