"""results.csv's compiled row formatter (harness.cosim.rows) against Python's own ``"%.12g" %``
(David Gay's correctly rounded dtoa): the same bytes for every number. Kind: behaviour, checked
against an independent implementation (Python's), on numbers chosen to break a formatter (random
bit patterns, every magnitude, ties and near-ties of the 12th digit, powers of ten, the
notation's switch points, zeros, infinities and NaNs), and the results writer's chunks against
rows formatted one by one."""
import io

import numpy as np
import pytest

from harness.cosim import master, rows


def _python(values):
    return "".join(f"{'%.12g' % v}\n" for v in np.asarray(values, dtype=float).tolist())


def _compiled(values):
    return rows.RowFormatter(1).text(np.asarray(values, dtype=float).reshape(-1, 1))


def _cases():
    rng = np.random.default_rng(38)
    bits = rng.integers(0, 2 ** 64, 50_000, dtype=np.uint64).view(np.float64)  # every exponent, NaN payloads
    magnitudes = rng.choice([-1.0, 1.0], 50_000) * 10.0 ** rng.uniform(-40.0, 60.0, 50_000)
    # 13 significant digits ending in 5 (exact ties where representable) and their neighbours
    ties = (rng.integers(10 ** 12, 10 ** 13, 20_000) * 10 + 5) * 10.0 ** rng.integers(-20, 10, 20_000).astype(float)
    near = np.concatenate([np.nextafter(ties, np.inf), np.nextafter(ties, -np.inf)])
    powers = 10.0 ** np.arange(-30, 40).astype(float)
    edges = np.concatenate([powers, np.nextafter(powers, 0.0), np.nextafter(powers, np.inf),
                            powers * (1 - 5e-13), powers * (1 - 4e-13), powers * (1 - 6e-13)])
    special = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 5e-324, -5e-324, 2.2250738585072014e-308,
               1.7976931348623157e308, 1e-4, 9.99999999999e-5, 99999999999.95, 999999999999.5, 1234567890125.0,
               0.1, 0.3, 1 / 3, 2 / 3, 0.005 * 3, 123456789012.0, 1e11, 1e12]
    decimals = rng.integers(-10 ** 7, 10 ** 7, 20_000) * 10.0 ** rng.integers(-9, 3, 20_000).astype(float)
    return {"random bits": bits, "every magnitude": magnitudes, "ties": ties, "beside ties": near,
            "powers of ten and switch points": np.concatenate([edges, -edges]), "special": special,
            "short decimals": decimals}


@pytest.mark.parametrize("kind", list(_cases()))
def test_compiled_rows_are_pythons_bytes(kind):
    values = _cases()[kind]
    assert _compiled(values) == _python(values)


def test_undecided_numbers_are_rare_and_left_to_python():
    """The ties of the 12th digit cannot be decided by the compiled scaling: each is marked and
    its row formatted by Python; values of a run (a few significant digits of noise) are almost
    never undecided."""
    f = rows.RowFormatter(1)
    ties = np.array([[1234567890125.0], [0.5], [2.5e-7]])
    assert f.text(ties) == _python(ties[:, 0])
    assert f.undecided[:3].tolist() == [1, 0, 0]
    values = np.random.default_rng(1).normal(size=(2000, 71))
    f = rows.RowFormatter(71)
    assert f.text(values) == "".join(f.row_format % tuple(r) for r in values.tolist())
    assert f.undecided[:2000].mean() < 0.03


def test_writer_chunks_equal_rows_formatted_one_by_one():
    """Behaviour of the results writer: rows handed over in chunks of any size (the compiled
    loop's, a Ctrl-C's single row) end up in the file exactly as each row formatted alone."""
    rng = np.random.default_rng(7)
    table = rng.normal(size=(500, 9)) * 10.0 ** rng.integers(-8, 8, (500, 9))
    table[rng.random(table.shape) < 0.01] = np.nan
    fh = io.StringIO()
    writer = master._RowWriter(fh, table.shape[1])
    k = 0
    while k < len(table):
        n = int(rng.integers(1, 60))
        writer.put(table[k:k + n], flush=bool(n % 2))
        k += n
    writer.close()
    assert fh.getvalue() == "".join(rows.row_format(9) % tuple(r) for r in table.tolist())


def test_undecided_rows_anywhere_in_a_chunk_keep_their_places():
    """Behaviour: a chunk whose undecided rows (ties of the 12th digit) lie first, last, side by
    side or alone among decided ones is the rows formatted one by one by Python, in order."""
    rng = np.random.default_rng(11)
    table = rng.normal(size=(40, 5))
    for i in (0, 7, 8, 9, 20, 39):  # first, a run of three, one alone, last
        table[i, int(rng.integers(0, 5))] = 1234567890125.0
    f = rows.RowFormatter(5)
    assert f.text(table) == "".join(f.row_format % tuple(r) for r in table.tolist())
    assert np.flatnonzero(f.undecided[:40]).tolist() == [0, 7, 8, 9, 20, 39]
