"""Issue 22: the held-out phrasing set, and the caption side's coverage of every label.

``benchmarks/free_phrasing_prompts.json`` was written by hand, before any
tuning, in the words people use; it must stay held out, so no training or
caption code may read it, and none of its prompts may be a caption the
tables can make.
"""

from __future__ import annotations

import collections
import json
import os
import re

import pytest

from core.data.captions import (
    BANDAI_CONTENTS,
    KNOWN_CONTENTS,
    KNOWN_STYLES,
    captions_for,
    content_phrases,
    style_adverbs,
    style_phrases,
    style_subjects,
)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PROMPTS_FILE = os.path.join(ROOT, "benchmarks", "free_phrasing_prompts.json")


def _prompts() -> list[dict]:
    with open(PROMPTS_FILE, encoding="utf-8") as fh:
        return json.load(fh)


# --- the held-out set ---------------------------------------------------------

def test_held_out_set_is_well_formed():
    prompts = _prompts()
    assert len(prompts) >= 150
    assert all(set(p) == {"prompt", "content", "style"} for p in prompts)
    texts = [p["prompt"] for p in prompts]
    assert len(set(texts)) == len(texts)
    assert all(isinstance(t, str) and t.strip() == t and t for t in texts)
    assert {p["content"] for p in prompts} <= KNOWN_CONTENTS
    assert {p["style"] for p in prompts} - {""} <= KNOWN_STYLES


def test_held_out_set_covers_every_content_and_style_several_times():
    prompts = _prompts()
    contents = collections.Counter(p["content"] for p in prompts)
    styles = collections.Counter(p["style"] for p in prompts if p["style"])
    for content in KNOWN_CONTENTS:
        assert contents[content] >= (3 if content in BANDAI_CONTENTS else 2), content
    for style in KNOWN_STYLES:
        assert styles[style] >= 3, style


def test_held_out_set_has_lengths_from_three_words_to_two_sentences():
    lengths = [len(p["prompt"].split()) for p in _prompts()]
    assert min(lengths) <= 3 and max(lengths) >= 12
    assert sum(len(re.findall(r"[.!?](?:\s|$)", p["prompt"])) >= 2 for p in _prompts()) >= 3


def test_no_held_out_prompt_is_a_caption_the_tables_make():
    plain = ("a person", "someone", "somebody", "the person", "a human", "a man", "a woman")
    for p in _prompts():
        text = " ".join(p["prompt"].lower().split()).rstrip(".!?")
        style = p["style"] or "normal"
        vps = content_phrases(p["content"])
        subjects = style_subjects(style) + plain
        assert text not in {f"{s} {vp}" for s in subjects for vp in vps}, p
        assert text not in captions_for(p["content"], style, n=30), p
        assert text not in set(vps) | set(style_phrases(style)), p


def test_no_training_or_caption_code_reads_the_held_out_set():
    readers = []
    for top in ("core", "scripts", "diffusionphase_addon"):
        for folder, _, files in os.walk(os.path.join(ROOT, top)):
            for name in files:
                if name.endswith((".py", ".sh", ".json", ".toml", ".cfg")):
                    path = os.path.join(folder, name)
                    with open(path, encoding="utf-8", errors="replace") as fh:
                        text = fh.read()
                        if "free_phrasing_prompts" in text or "free_phrasing_dev" in text:
                            readers.append(os.path.relpath(path, ROOT))
    assert readers == [], f"held-out or development prompts are read by {readers}"


@pytest.mark.parametrize("name, least", [("free_phrasing_dev_prompts.json", 50),
                                         ("free_phrasing_dev2_prompts.json", 200)])
def test_the_development_sets_share_no_prompt_with_the_held_out_set(name, least):
    with open(os.path.join(ROOT, "benchmarks", name)) as fh:
        dev = json.load(fh)
    held = {" ".join(p["prompt"].lower().split()) for p in _prompts()}
    assert len(dev) >= least and all(p["prompt"] and "content" in p and "style" in p for p in dev)
    assert {p["content"] for p in dev} <= KNOWN_CONTENTS
    assert {p["style"] for p in dev} - {""} <= KNOWN_STYLES
    assert not [p["prompt"] for p in dev if " ".join(p["prompt"].lower().split()) in held]


# --- the caption side's coverage ------------------------------------------------

_FUNCTION_WORDS = frozenset(
    "a an the and with of in on as if to like way manner someone person who is has its own".split()
)


def _style_words(style: str) -> set[str]:
    words = {w for phrase in style_phrases(style) for w in re.findall(r"[a-z'-]+", phrase)}
    return words - _FUNCTION_WORDS - {"man", "woman", "person", "someone"}


@pytest.mark.parametrize("content", sorted(KNOWN_CONTENTS))
def test_caption_rules_cover_every_content_with_several_phrasings(content):
    assert len(set(content_phrases(content))) >= 3
    assert len({c.split(" ", 2)[-1] for c in captions_for(content, "normal", n=8)}) >= 3


@pytest.mark.parametrize("style", sorted(KNOWN_STYLES))
def test_caption_rules_cover_every_style_with_several_phrasings_and_synonyms(style):
    assert len(set(style_subjects(style))) >= 3
    if style != "normal":
        assert len(set(style_adverbs(style))) >= 3
        # Synonyms, not one word repeated: at least six different style words.
        assert len(_style_words(style) - set(style.split("-"))) >= 6, sorted(_style_words(style))


@pytest.mark.parametrize("style,synonyms", [
    ("exhausted", {"wiped-out", "drained", "depleted"}),
    ("tired", {"weary", "sleepy", "drowsy", "fatigued"}),
    ("elderly", {"old", "senior", "aged", "frail", "stoop"}),
    ("active", {"energetic", "lively", "vigorous", "dynamic"}),
    ("youthful", {"young", "teenager", "youngster"}),
    ("feminine", {"graceful", "ladylike", "elegant", "dainty"}),
    ("masculine", {"manly", "macho", "burly", "brawny"}),
    ("happy", {"cheerful", "joyful", "merry", "glad"}),
    ("sad", {"unhappy", "gloomy", "miserable", "downcast"}),
    ("angry", {"furious", "annoyed", "enraged", "fuming"}),
    ("proud", {"haughty", "self-assured", "arrogant", "dignified"}),
    ("not-confident", {"shy", "timid", "nervous", "bashful", "meek"}),
    ("childish", {"child", "kid", "playful"}),
    ("giant", {"huge", "enormous", "towering", "hulking"}),
    ("musical", {"theatrical", "dramatic", "stage", "showman"}),
])
def test_style_tables_hold_everyday_synonyms(style, synonyms):
    words = _style_words(style)
    assert len(synonyms & words) >= 3, sorted(synonyms - words)
