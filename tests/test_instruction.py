"""Instruction parsing: targets, synonyms, plurals, landmarks with relations, rooms, errors."""

import pytest

from scenes import categories
from systems.decision.instruction import (RELATIONS, InstructionError, LandmarkHint, NavigationTask,
                                          parse_instruction)


def hints(task: NavigationTask) -> list[tuple[str, str, str]]:
    return [(h.kind, h.name, h.relation) for h in task.landmark_hints]


def test_paper_example_target_and_landmark():
    dut = parse_instruction(None, "find the cat hiding behind the sofa")
    assert dut.target_name == "cat" and dut.target_id == categories.id_of("cat")
    assert dut.landmark_hints == [LandmarkHint(category_id=categories.id_of("sofa"), name="sofa",
                                               relation="behind", kind="object")]
    assert dut.raw == "find the cat hiding behind the sofa"


def test_landmark_first_then_target():
    dut = parse_instruction(None, "Behind the couch, find the cat.")
    assert dut.target_name == "cat"
    assert hints(dut) == [("object", "sofa", "behind")]


@pytest.mark.parametrize("target, name", [
    ("cat", "cat"), ("couch", "sofa"), ("TV", "tv_monitor"), ("television", "tv_monitor"),
    ("tv_monitor", "tv_monitor"), ("tv monitor", "tv_monitor"), ("Garbage Can", "trash_can"),
    ("potted-plant", "plant"), ("chairs", "chair"), ("trash cans", "trash_can"),
    ("couches", "sofa"), ("bins", "trash_can"), ("backpacks", "backpack"),
])
def test_target_argument_names_synonyms_plurals(target, name):
    dut = parse_instruction(target, None)
    assert dut.target_name == name
    assert dut.target_id == categories.id_of(name)
    assert dut.landmark_hints == [] and dut.raw == ""


@pytest.mark.parametrize("text, name", [
    ("go to the garbage can", "trash_can"),
    ("find a potted plant", "plant"),
    ("find chairs", "chair"),
    ("look for the television", "tv_monitor"),
    ("navigate to the toilets please", "toilet"),
    ("where is my backpack?", "backpack"),
])
def test_free_text_target(text, name):
    assert parse_instruction(None, text).target_name == name


@pytest.mark.parametrize("text, expected", [
    ("find the cat under the bed", ("object", "bed", "under")),
    ("find the cat underneath the bed", ("object", "bed", "under")),
    ("find the chair near the desk", ("object", "desk", "near")),
    ("find the chair next to the table", ("object", "table", "next to")),
    ("find the backpack on the shelf", ("object", "shelf", "on")),
    ("find the backpack on top of the cabinet", ("object", "cabinet", "on")),
    ("find the cat in the wardrobe", ("object", "wardrobe", "in")),
    ("find the bin beside the fridge", ("object", "refrigerator", "beside")),
    ("find the tv in front of the sofa", ("object", "sofa", "in front of")),
    ("find the plant behind the big red sofa", ("object", "sofa", "behind")),
    ("find the cat and the sofa", ("object", "sofa", "near")),  # no relation word -> near
])
def test_relations(text, expected):
    dut = parse_instruction(None, text)
    assert hints(dut) == [expected]
    assert expected[2] in RELATIONS


def test_rooms_and_landmarks_together():
    dut = parse_instruction(None, "find chairs near the big wooden table in the dining room")
    assert dut.target_name == "chair"
    assert hints(dut) == [("object", "table", "near"), ("room", "dining_room", "in")]
    assert [h.name for h in dut.room_hints] == ["dining_room"]
    assert [h.name for h in dut.object_hints] == ["table"]
    assert dut.room_hints[0].category_id is None


def test_room_word_modifying_an_object():
    dut = parse_instruction(None, "find the trash can near the kitchen counter")
    assert dut.target_name == "trash_can"
    assert sorted(hints(dut)) == [("object", "counter", "near"), ("room", "kitchen", "in")]


def test_target_argument_with_instruction_landmarks():
    dut = parse_instruction("cat", "find the cat under the bed in the bedroom")
    assert dut.target_name == "cat"
    assert hints(dut) == [("object", "bed", "under"), ("room", "bedroom", "in")]


def test_goal_landmark_is_not_taken_as_target():
    dut = parse_instruction(None, "near the bed, look for a plant")
    assert dut.target_name == "plant"
    assert hints(dut) == [("object", "bed", "near")]


def test_other_is_never_a_room():
    dut = parse_instruction(None, "find the other chair in the office")
    assert hints(dut) == [("room", "office", "in")]


def test_unknown_target_argument_lists_vocabulary():
    with pytest.raises(InstructionError) as e:
        parse_instruction("giraffe", None)
    msg = str(e.value)
    assert "giraffe" in msg
    for name in categories.goal_names():
        assert name in msg
    assert "couch" in msg and "garbage can" in msg


def test_non_goal_target_is_rejected():
    with pytest.raises(InstructionError, match="not a goal category"):
        parse_instruction("sink", None)


def test_unknown_word_in_text_lists_it_and_vocabulary():
    with pytest.raises(InstructionError) as e:
        parse_instruction(None, "find the giraffe near the sofa")
    msg = str(e.value)
    assert "unknown words: giraffe" in msg and "landmarks only: sofa" in msg
    assert all(name in msg for name in categories.goal_names())


def test_no_target_at_all():
    with pytest.raises(InstructionError):
        parse_instruction(None, None)
    with pytest.raises(InstructionError):
        parse_instruction("", "")


def test_word_mapper_is_off_by_default_and_used_for_unseen_words():
    calls = []

    def mapper(word):
        calls.append(word)
        return "cat" if word in ("kitty", "dog") else None

    with pytest.raises(InstructionError):
        parse_instruction(None, "find the kitty behind the sofa")
    dut = parse_instruction(None, "find the kitty behind the sofa", word_mapper=mapper)
    assert dut.target_name == "cat" and hints(dut) == [("object", "sofa", "behind")]
    assert parse_instruction("dog", None, word_mapper=mapper).target_name == "cat"
    calls.clear()
    parse_instruction("chair", "find the chair", word_mapper=mapper)
    assert calls == []  # known words never reach the mapper


def test_word_mapper_answer_is_validated():
    with pytest.raises(InstructionError, match="not a goal category"):
        parse_instruction("kitty", None, word_mapper=lambda w: "sink")
