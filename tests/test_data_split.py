import pytest

from warpsky.data.split import (SplitError, check_split, read_nerfw_tsv, read_test_list, split_every_k,
                                split_from_list, write_nerfw_tsv)


def test_read_photo_tourism_style_tsv(tmp_path):
    p = tmp_path / "s.tsv"
    p.write_text("filename\tid\tsplit\tdataset\n"
                 "a.jpg\t0\ttrain\tbrandenburg\n"
                 "b.jpg\t\ttest\tbrandenburg\n"  # Photo Tourism leaves some ids empty
                 "\n"
                 "c.jpg\t7\ttrain\tbrandenburg\n")
    assert read_nerfw_tsv(p) == {"a.jpg": "train", "b.jpg": "test", "c.jpg": "train"}


@pytest.mark.parametrize(
    "body,match",
    [("name\tid\tsplit\n", "header"), ("filename\tid\tsplit\na.jpg\t1\n", r"s.tsv:2: expected at least 3"),
     ("filename\tid\tsplit\na.jpg\t1\tval\n", r"s.tsv:2: split must be"),
     ("filename\tid\tsplit\na.jpg\t1\ttrain\na.jpg\t2\ttest\n", r"s.tsv:3: a.jpg is listed twice")],
)
def test_malformed_tsv_names_file_and_line(tmp_path, body, match):
    (tmp_path / "s.tsv").write_text(body)
    with pytest.raises(SplitError, match=match):
        read_nerfw_tsv(tmp_path / "s.tsv")


def test_write_read_round_trip(tmp_path):
    split = {"x.png": "test", "y.png": "train"}
    write_nerfw_tsv(tmp_path / "s.tsv", split, dataset="demo")
    assert (tmp_path / "s.tsv").read_text().splitlines() == [
        "filename\tid\tsplit\tdataset", "x.png\t0\ttest\tdemo", "y.png\t1\ttrain\tdemo"]
    assert read_nerfw_tsv(tmp_path / "s.tsv") == split
    assert [p.name for p in tmp_path.iterdir()] == ["s.tsv"]  # no temporary file left


def test_every_k_and_list():
    names = [f"{i:02d}.jpg" for i in range(10)][::-1]
    s = split_every_k(names, 4)
    assert sorted(n for n, v in s.items() if v == "test") == ["00.jpg", "04.jpg", "08.jpg"]
    assert split_from_list(names, ["03.jpg"])["03.jpg"] == "test"
    assert sum(v == "test" for v in split_from_list(names, ["03.jpg"]).values()) == 1
    with pytest.raises(SplitError, match="zz.jpg"):
        split_from_list(names, ["zz.jpg"])
    with pytest.raises(SplitError, match="k >= 2"):
        split_every_k(names, 1)


def test_check_split_keeps_registered_and_flags_missing():
    assert check_split({"a": "train", "b": "test", "unregistered": "train"}, ["b", "a"], "f.tsv") == {"b": "test", "a": "train"}
    with pytest.raises(SplitError, match=r"f.tsv has no entry for 1 photos.*'c'"):
        check_split({"a": "train"}, ["a", "c"], "f.tsv")


def test_test_list_file(tmp_path):
    p = tmp_path / "test.txt"
    p.write_text("  b.jpg\n\na.jpg  \n")
    assert read_test_list(p) == ["b.jpg", "a.jpg"]
    p.write_text("a.jpg\nb.jpg\na.jpg\n")
    with pytest.raises(SplitError, match=r"test.txt:3: a.jpg is listed twice"):
        read_test_list(p)
    p.write_text("\n  \n")
    with pytest.raises(SplitError, match=r"test list .*test.txt names no photo"):
        read_test_list(p)
    with pytest.raises(SplitError, match=r"test list .*missing.txt does not exist"):
        read_test_list(tmp_path / "missing.txt")
