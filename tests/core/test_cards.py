"""The shipped model and policy cards are cards: at most a screenful or two, naming every file of their
folder, pointing at their experiment log outside the package, and giving commands that are real — every
``agilesight …`` line parses with the CLI's own parser, every ``python -c`` compiles, every benchmark
script exists and takes the flags the card gives it."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from agilesight.app.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 120

# card → (experiment log, commands the card must give to make and to measure its model)
CARDS = {
    "vision/weights/MODEL_CARD.md": (
        "docs/experiments/detector.md",
        [
            "agilesight data render",
            "agilesight vision train",
            "agilesight vision train-refiner",
            "agilesight vision export",
            "agilesight vision val",
            "python benchmarks/bench_detector.py",
            "python benchmarks/bench_finetune_cyberzoo.py",
            "agilesight demo",
            "agilesight fly",
        ],
    ),
    "policy_runtime/models/POLICY_CARD.md": (
        "docs/experiments/policy.md",
        [
            "agilesight policy train",
            "agilesight fly",
            "python benchmarks/bench_policy_env.py",
        ],
    ),
}


def _code_blocks(text: str) -> list[str]:
    return text.split("```")[1::2]


def _expand(token: str, env: dict[str, str]) -> list[str]:
    """A shell word after variable expansion: ``$X`` alone splits into words, inside a word it is text."""
    whole = re.fullmatch(r"\$(\w+)", token)
    if whole:
        return shlex.split(env[whole.group(1)])
    return [re.sub(r"\$(\w+)", lambda m: env[m.group(1)], token)]


def _statements(block: str) -> list[list[str]]:
    """The simple commands of a shell block (continuations joined, comments, ``;`` lists, ``VAR=…``
    assignments and ``for V in …; do …; done`` loops resolved) as argument lists."""
    env: dict[str, str] = {}
    out: list[list[str]] = []
    for line in re.sub(r"\\\n\s*", " ", block).splitlines():
        lex = shlex.shlex(line, posix=True, punctuation_chars=";")
        lex.whitespace_split = True
        lex.commenters = "#"
        parts: list[list[str]] = [[]]
        for tok in lex:
            if tok == ";":
                parts.append([])
            else:
                parts[-1].append(tok)
        loop: tuple[str, list[str]] | None = None
        for words in filter(None, parts):
            if len(words) == 1 and re.fullmatch(r"\w+=.*", words[0]):
                name, value = words[0].split("=", 1)
                env[name] = value
            elif words[0] == "for":
                assert words[2] == "in", line
                loop = (words[1], words[3:])
            elif words[0] == "do" and loop is not None:
                for value in loop[1]:
                    scope = {**env, loop[0]: value}
                    out.append([w for t in words[1:] for w in _expand(t, scope)])
            elif words[0] != "done":
                out.append([w for t in words for w in _expand(t, env)])
    return out


def _commands(card: str) -> list[list[str]]:
    text = (ROOT / card).read_text()
    return [argv for block in _code_blocks(text) for argv in _statements(block)]


@pytest.mark.parametrize("card", CARDS)
def test_card_is_short_and_names_its_files_and_log(card: str) -> None:
    path = ROOT / card
    text = path.read_text()
    n = len(text.splitlines())
    assert n <= MAX_LINES, f"{card}: {n} lines (a card is at most {MAX_LINES}; the log goes to docs/)"
    assert "## Reproduce" in text, f"{card}: no Reproduce section"
    shipped = sorted(p.name for p in path.parent.iterdir() if p.is_file() and p.suffix != ".py")
    for name in shipped:
        if name != path.name:
            # files may be named in full or by stem with a shared suffix (``detector.onnx``/``.pt``)
            assert name in text or f"`{Path(name).stem}." in text, f"{card}: does not say what {name} is"
    log = CARDS[card][0]
    assert log in text, f"{card}: does not point at its experiment log {log}"
    assert (ROOT / log).is_file(), log
    assert not (ROOT / Path(log).parts[0] / "__init__.py").exists()  # the log is not package data


@pytest.mark.parametrize("card", CARDS)
def test_card_gives_the_commands_that_make_and_measure_its_model(card: str) -> None:
    commands = [" ".join(argv) for argv in _commands(card)]
    reproduce = (ROOT / card).read_text().split("## Reproduce", 1)[1]
    assert _statements(_code_blocks(reproduce)[0]), f"{card}: an empty Reproduce block"
    for want in CARDS[card][1]:
        assert any(c == want or c.startswith(want + " ") for c in commands), f"{card}: no `{want} …`"


def _argvs() -> list[tuple[str, list[str]]]:
    return [(card, argv) for card in CARDS for argv in _commands(card)]


def _id(x: object) -> str:
    return " ".join(x)[:60] if isinstance(x, list) else str(x)


@pytest.mark.parametrize(("card", "argv"), _argvs(), ids=_id)
def test_card_command_is_real(card: str, argv: list[str]) -> None:
    if argv[0] == "agilesight":
        args = build_parser().parse_args(argv[1:])
        assert getattr(args, "func", None) is not None, argv
    elif argv[:2] == ["python", "-c"]:
        compile(argv[2], f"<{card}>", "exec")
    elif argv[0] == "python":
        script = ROOT / argv[1]
        assert script.is_file(), f"{card}: {argv[1]} does not exist"
        source = script.read_text()
        for flag in (a for a in argv[2:] if a.startswith("--")):
            assert f'"{flag}"' in source, f"{card}: {argv[1]} takes no {flag}"
    else:
        pytest.fail(f"{card}: a command the test does not know how to check: {' '.join(argv)}")


def test_statements_resolve_variables_loops_and_continuations() -> None:
    block = 'R="agilesight vision x"; D="--a 1 --b 2"\n$R --c $D  # note\n'
    block += "for n in p q; do $R --m w/$n.pt; done\n"
    block += "agilesight demo \\\n  --out runs/demo\n"
    assert _statements(block) == [
        ["agilesight", "vision", "x", "--c", "--a", "1", "--b", "2"],
        ["agilesight", "vision", "x", "--m", "w/p.pt"],
        ["agilesight", "vision", "x", "--m", "w/q.pt"],
        ["agilesight", "demo", "--out", "runs/demo"],
    ]
