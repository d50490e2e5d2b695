"""The command line: help reads like a manual, bad input exits 2 with a message and no
traceback."""

import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args],
                          capture_output=True, text=True, timeout=120)


def _subcommands():
    from orchestrator.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return parser, sub.choices


def test_help_lists_every_command_and_every_option():
    """``uvms-cosim --help`` names every subcommand the parser has, with its one-line help;
    each ``uvms-cosim CMD --help`` exits 0 and shows every option that command accepts (the
    parser's own list, so an option added without help text or a command left out of the
    overview fails here)."""
    parser, commands = _subcommands()
    r = _run("--help")
    assert r.returncode == 0
    listed = {line.split()[0] for line in r.stdout.splitlines()
              if line.startswith("    ") and line.split()}
    assert set(commands) <= listed, set(commands) - listed
    for name, sub in commands.items():
        r = _run(name, "--help")
        assert r.returncode == 0, name
        for action in sub._actions:
            for flag in action.option_strings:
                assert flag in r.stdout, (name, flag)
            if action.option_strings and action.help is None:
                raise AssertionError(f"{name} {action.option_strings[0]} has no help text")


def test_choices_and_defaults_come_from_the_one_place():
    """The backends, the presets and the FMU folder every command offers are the ones in
    orchestrator.defaults (written once): a command that types its own list fails here."""
    from orchestrator.defaults import BACKENDS, DEFAULT_FMU_DIR, PRESET_NAMES
    _, commands = _subcommands()
    seen = set()
    for name, sub in commands.items():
        for action in sub._actions:
            if "--backend" in action.option_strings:
                assert tuple(action.choices) == BACKENDS and action.default == BACKENDS[0]
                seen.add("backend")
            if "--fmu-dir" in action.option_strings:
                assert action.default == DEFAULT_FMU_DIR and DEFAULT_FMU_DIR.is_absolute()
                seen.add("fmu-dir")
            if "--algorithm" in action.option_strings:
                from orchestrator.scenario import ALGORITHMS
                assert tuple(action.choices) == ALGORITHMS
                seen.add("algorithm")
            if "--workers" in action.option_strings:
                import inspect

                from orchestrator.batch.session import DEFAULT_WORKERS, run_batch
                assert action.default == DEFAULT_WORKERS == \
                    inspect.signature(run_batch).parameters["workers"].default
                seen.add("workers")
            if name == "build" and "--preset" in action.option_strings:
                assert tuple(action.choices) == (*PRESET_NAMES, "all")
                seen.add("preset")
    assert seen == {"backend", "fmu-dir", "preset", "algorithm", "workers"}


def test_bad_arguments_exit_2_without_traceback():
    for args in (("build", "--preset", "remus"), ("frobnicate",), ()):
        r = _run(*args)
        assert r.returncode == 2, (args, r.returncode)
        assert "Traceback" not in r.stderr
    r = _run("build", "--preset", "remus")
    assert "invalid choice: 'remus'" in r.stderr and "mares" in r.stderr


def test_each_command_documents_itself_once():
    """A subcommand's one-line help and its --help description are its function's
    docstring (orchestrator.commands), written once: the parser holds no second copy."""
    import inspect
    _, commands = _subcommands()
    parser, _ = _subcommands()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    helps = {a.dest: a.help for a in sub._choices_actions}
    for name, p in commands.items():
        doc = inspect.getdoc(p.get_default("func")) or ""
        if name == "parameters":          # its parser lives with its table (scenario_docs)
            continue
        first = " ".join(doc.split("\n\n")[0].split())
        assert helps[name] == first, name
        last = p.description.splitlines()[-1]          # after any {placeholder} line
        assert p.description and last in doc, name
