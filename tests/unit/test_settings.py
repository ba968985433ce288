"""The settings registry (dicpipe/settings.py): every correlate/simulate setting declared once.

The command-line options, the dataclass fields and the registry's names are the same set;
the defaults of CorrelateOptions, IcgnOptions, Camera and SpeckleOptions are the
registry's; the docs' option tables are what the registry writes; and its checks give
the one-sentence errors.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

import pytest
import typer

from dicpipe.cli.main import app
from dicpipe.errors import ParameterError
from dicpipe.settings import CORRELATE, DEFAULT_TOLERANCE, DOCS, REGISTRIES, SIMULATE, page_with_table

REPO = Path(__file__).resolve().parents[2]
# The options every command has, or that are not settings (paths of inputs and outputs).
NOT_SETTINGS = {"reference", "deformed", "output", "threads", "overwrite", "quiet"}


def _command_params(name: str) -> set[str]:
    group = typer.main.get_command(app)
    return {param.name for param in group.commands[name].params}


@pytest.mark.parametrize("command", ["correlate", "simulate"])
def test_the_command_line_options_are_the_registry_settings(command):
    registry = REGISTRIES[command]
    cli_settings = {setting.name for setting in registry if setting.cli}
    assert _command_params(command) - NOT_SETTINGS == cli_settings


@pytest.mark.parametrize("module", ["dicpipe/cli/correlate.py", "dicpipe/cli/simulate.py"])
def test_the_commands_declare_no_setting_of_their_own(module):
    """The command functions take ``settings``; no setting is a parameter with a default of its own."""
    tree = ast.parse((REPO / module).read_text())
    command = next(node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "command")
    parameters = {arg.arg for arg in command.args.args + command.args.kwonlyargs}
    assert parameters == NOT_SETTINGS - ({"reference", "deformed"} if "simulate" in module else set()) | {"settings"}


def test_correlate_options_fields_are_the_registry_settings_with_their_defaults():
    from dicpipe.correlate import pipeline
    from dicpipe.correlate.options import CorrelateOptions

    assert pipeline.CorrelateOptions is CorrelateOptions  # re-exported, declared once
    fields = {field.name: field.default for field in dataclasses.fields(CorrelateOptions)}
    assert list(fields) == [setting.name for setting in CORRELATE if setting.field]
    assert fields == {setting.name: setting.default for setting in CORRELATE if setting.field}
    assert "class CorrelateOptions" not in (REPO / "dicpipe/correlate/pipeline.py").read_text()


def test_icgn_camera_and_speckle_defaults_come_from_the_registry():
    from dicpipe.correlate.icgn import SHAPE_FUNCTIONS, IcgnOptions
    from dicpipe.correlate.zncc import SEARCH_METHODS
    from dicpipe.simulate.camera import Camera
    from dicpipe.simulate.pair import SpeckleOptions

    icgn = IcgnOptions(subset_size=21)
    assert (icgn.max_iterations, icgn.tolerance) == (CORRELATE.default("max_iterations"), DEFAULT_TOLERANCE)
    # the refinement's own default is the affine subset, where the pipeline's "auto" starts
    assert CORRELATE.default("shape_function") == "auto" and icgn.shape_function == "affine"
    assert SHAPE_FUNCTIONS == ("affine", "quadratic")  # the refinement's; "auto" chooses between them per point
    assert set(SHAPE_FUNCTIONS) < set(CORRELATE["shape_function"].choices)
    from dicpipe.correlate.guesses.seeded import SEED_MIN_ZNCC
    from dicpipe.settings import DEFAULT_SEED_ZNCC

    assert SEED_MIN_ZNCC is DEFAULT_SEED_ZNCC
    assert SEARCH_METHODS is CORRELATE["search_method"].choices
    assert dataclasses.asdict(Camera()) == SIMULATE.group_defaults("camera")
    assert dataclasses.asdict(SpeckleOptions()) == SIMULATE.group_defaults("speckles")
    assert set(SIMULATE.group("camera")) == {field.name for field in dataclasses.fields(Camera)}


@pytest.mark.parametrize("command", ["correlate", "simulate"])
def test_the_docs_tables_are_what_the_registry_writes(command):
    """Fails when a setting changed and ``python -m dicpipe.settings --write-docs`` was not run."""
    text = (DOCS / f"{command}.md").read_text()
    assert page_with_table(text, REGISTRIES[command]) == text, "run: python -m dicpipe.settings --write-docs"


@pytest.mark.parametrize("setting", [*CORRELATE, *SIMULATE], ids=lambda setting: setting.name)
def test_every_setting_is_described_and_its_default_passes_its_check(setting):
    assert setting.help.endswith((".", ")")) and "``" not in setting.help and setting.help[0].isalnum()
    assert setting.kind is bool or not setting.cli or setting.metavar, "an option needs a metavar"
    setting.check(setting.default)


@pytest.mark.parametrize(("values", "words"), [
    ({"step": 0}, "--step must be a whole number >= 1, not 0."),
    ({"subset_size": 20}, "--subset-size must be an odd integer of at least 5 px, not 20."),
    ({"subset_size": True}, "--subset-size must be an odd integer"),
    ({"max_iterations": 20_000}, "--max-iterations must be at most 10000"),
    ({"prefilter_sigma": float("nan")}, "--prefilter-sigma must be a number in [0.0, 100.0], not nan."),
    ({"zncc_threshold": 1.5}, "--zncc-threshold must be a number in [-1.0, 1.0], not 1.5."),
    ({"min_mask_fraction": 0.0}, "--min-mask-fraction must be a number in (0.0, 1.0], not 0.0."),
    ({"method": "fast"}, "--method must be basic or extended, not 'fast'."),
    ({"initial_guess": "guess"}, "--initial-guess must be one of auto, search, seeded, features, not 'guess'."),
    ({"tolerance": "tight"}, "--tolerance must be a positive number of pixels or 'paper', not 'tight'."),
    ({"tolerance": 0.0}, "--tolerance must be a number in (0.0, 1.0], not 0.0."),
    ({"seed_point": (1.0, float("inf"))}, "--seed-point must be two numbers X,Y"),
    ({"roi": (0, 0, 10)}, "--roi must be 4 whole numbers X0,Y0,X1,Y1"),
    ({"curvature_correction": "yes"}, "--curvature-correction must be true or false, not 'yes'."),
])
def test_correlate_checks_give_one_sentence_naming_the_option(values, words):
    from dicpipe.correlate.options import CorrelateOptions

    with pytest.raises(ParameterError) as info:
        CorrelateOptions(**values)
    message = str(info.value)
    assert message.startswith(words) and message.endswith(".") and "\n" not in message


@pytest.mark.parametrize(("values", "words"), [
    ({"bit_depth": 12}, "--bit-depth must be 8 or 16, not 12."),
    ({"speckle": 1.5}, "--speckle-grey must be a number in [0.0, 1.0], not 1.5."),
    ({"full_well": -1.0}, "--shot-noise must be a number >= 0.0, not -1.0."),
    ({"contrast": 0.0}, "--contrast must be a number > 0.0, not 0.0."),
    ({"blur_oversample": 65}, "--blur-oversample must be at most 64, not 65."),
    ({"blur_method": "fft"}, "--blur-method must be continuous or discrete, not 'fft'."),
])
def test_camera_checks_name_the_simulate_options(values, words):
    from dicpipe.simulate.camera import Camera

    with pytest.raises(ParameterError, match="^" + words.replace("[", r"\[").replace("(", r"\(")
                       .replace(".", r"\.")):
        Camera(**values)


def test_the_command_line_text_is_parsed_by_the_registry():
    assert CORRELATE.parse("roi", "0, 0, 64,48") == (0, 0, 64, 48)
    assert CORRELATE.parse("seed_point", "10.5,3") == (10.5, 3.0)
    assert CORRELATE.parse("tolerance", "paper") == "paper" and CORRELATE.parse("tolerance", "1e-4") == 1e-4
    assert SIMULATE.parse("size", "640x480") == (640, 480) and SIMULATE.parse("size", "500") == (500, 500)
    assert SIMULATE.parse("param", ["u=0.5", "v = 1e-3*y"]) == {"u": "0.5", "v": "1e-3*y"}
    for registry, name, text, words in [(CORRELATE, "roi", "1,2,3", "--roi must be 4 whole numbers"),
                                        (CORRELATE, "tolerance", "tight", "--tolerance must be a positive"),
                                        (SIMULATE, "size", "64x0", "--size must be W or WxH"),
                                        (SIMULATE, "param", ["u"], "--param must be KEY=VALUE")]:
        with pytest.raises(ParameterError, match=words):
            registry.parse(name, text)


def test_icgn_options_name_the_settings_as_in_python():
    from dicpipe.correlate.icgn import IcgnOptions

    with pytest.raises(ParameterError, match=r"^shape_function must be affine or quadratic, not 'cubic'\.$"):
        IcgnOptions(subset_size=21, shape_function="cubic")
    assert IcgnOptions(subset_size=21, tolerance=None).tolerance == DEFAULT_TOLERANCE


def test_a_new_setting_is_one_entry(monkeypatch):
    """Appending one Setting gives the command-line option, the dataclass field and the docs row."""
    from dicpipe.cli._common import with_settings
    from dicpipe.settings import Registry, Setting, markdown_table, options_dataclass

    registry = Registry("demo", (*CORRELATE.settings, Setting(
        "working_distance", float, None, unit="mm", minimum=0.0, low_open=True, metavar="MM",
        help="Distance from the lens to the specimen, mm.")))

    @options_dataclass(registry)
    class Options:
        """Options."""

    assert Options().working_distance is None and Options(working_distance=0.5).working_distance == 0.5
    with pytest.raises(ParameterError, match="--working-distance must be a number > 0.0"):
        Options(working_distance=-1.0)
    assert "| `--working-distance` | `MM` |" in markdown_table(registry)

    def command(output: str, settings: dict) -> None:
        """Demo."""

    wrapped = with_settings(registry)(command)
    assert "working_distance" in inspect.signature(wrapped).parameters
