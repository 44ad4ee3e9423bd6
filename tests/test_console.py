"""What a person sees on the console: the demo without warnings, bundled scenes without rename notes."""

import pathlib

from protocols import cli, scene

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_bundled_scenes_use_the_current_spelling():
    for name in scene.bundled_scenes():
        assert scene.load(name).notes == [], name


def test_the_demo_shears_aqs_to_0_2_without_the_stop_rule_and_the_readme_says_so():
    sc = scene.load(cli.DEMO_SCENE, cli.DEMO_AQS)
    assert sc["protocol"]["gamma_max"] == 0.2 and sc["protocol"]["stop_after_jammed"] == 0
    fr = scene.load(cli.DEMO_FRICTIONAL[0], cli.DEMO_FRICTIONAL[1])
    readme = (ROOT / "README.md").read_text()
    assert "strain 0.2 with the scene's stop rule off" in readme
    assert (
        f"N = {fr['system']['n']}, {fr['system']['samples']} samples, strain {fr['protocol']['gamma_max']:g}" in readme
    )
