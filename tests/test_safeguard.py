"""The ground-truth-free safeguard: it tells a map from its mirror image, its scores do not depend
on vertex order, pose in space or scale, and ``match(descriptor="auto")`` returns a candidate's map."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.pipeline import Candidates, MatchConfig, match, resolve_descriptor, wks_descriptor
from torch_fmaps.pointwise import EdgeLengths
from torch_fmaps.safeguard import MapScorer, MapScores, map_agreement, pick_best, pick_reserve, rivals

from layer_helpers import bumpy_sphere, rotation

K = 30


def _reflected(mesh: tf.TriangleMesh) -> tf.TriangleMesh:
    """The mirror image ``x -> -x``, faces rewound so that the normals still point outwards (as
    in any mesh file of a mirrored body): a reflection reverses orientation."""
    return tf.TriangleMesh(mesh.verts * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64),
                           mesh.faces[:, [0, 2, 1]])


def _bases(mesh_x: tf.TriangleMesh, mesh_y: tf.TriangleMesh) -> tuple[tf.SpectralBasis, tf.SpectralBasis]:
    return tf.SpectralBasis.from_mesh(mesh_x, K), tf.SpectralBasis.from_mesh(mesh_y, K)


def _unit_edge_lengths(mesh_x: tf.TriangleMesh, mesh_y: tf.TriangleMesh) -> EdgeLengths:
    """y's edge lengths against x's positions, both at unit area, as ``match`` compares rivals."""
    return EdgeLengths(mesh_x.verts / mesh_x.area ** 0.5, mesh_y.verts / mesh_y.area ** 0.5, mesh_y.faces)


def _moved(mesh: tf.TriangleMesh, seed: int, scale: float = 1.0) -> tf.TriangleMesh:
    return tf.TriangleMesh(scale * mesh.verts @ rotation(seed).T + 0.4, mesh.faces)


@pytest.fixture(scope="module")
def symmetric_pair():
    """A shape symmetric under ``x -> -x``, a rotated, scaled and vertex-permuted copy, the true
    map ``perm`` and its mirror image ``mirror[perm]`` (an isometry too, but orientation-reversing)."""
    mesh_x = bumpy_sphere(3, mirror_symmetric=True)
    dist, mirror = torch.cdist(_reflected(mesh_x).verts, mesh_x.verts).min(1)
    assert float(dist.max()) < 1e-6  # the reflection maps vertices onto vertices
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(3))
    mesh_y = _moved(mesh_x, 1, scale=2.5).permuted(perm)
    return mesh_x, mesh_y, perm, mirror[perm]


def test_true_map_beats_its_mirror_image(symmetric_pair):
    mesh_x, mesh_y, perm, mirrored = symmetric_pair
    scorer = MapScorer(mesh_x, mesh_y, *_bases(mesh_x, mesh_y))
    true, mirror = scorer.score(perm), scorer.score(mirrored)
    assert true.orientation > 0.99 and true.orientation_raw > 0.99
    assert mirror.orientation < 0.01 and mirror.orientation_raw < 0.01
    # both are bijective isometries: coverage and the Laplacian term cannot tell them apart
    assert true.coverage == mirror.coverage == 1.0
    assert true.laplacian < 1e-6 and mirror.laplacian < 1e-6
    assert true.score == pytest.approx(true.orientation - scorer.w_isometry * true.laplacian)
    # and so does the stretch: both keep every edge length (at unit area, the copy's scale undone)
    edges = _unit_edge_lengths(mesh_x, mesh_y)
    assert edges.stretch(perm) < 1e-12 and edges.stretch(mirrored) < 1e-12
    assert pick_best([mirror, true]) == 1 and pick_best([true, mirror]) == 0


def test_identity_onto_a_reflected_copy_reverses_orientation():
    """A shape with no symmetry and its mirror image: the vertex identity is orientation-reversing
    (score 0), the identity onto a rigidly moved copy keeps it (score 1)."""
    mesh = bumpy_sphere(3)
    identity = torch.arange(mesh.n_verts)
    for copy, expected in ((_moved(mesh, 2), 1.0), (_reflected(mesh), 0.0)):
        scores = MapScorer(mesh, copy, *_bases(mesh, copy)).score(identity)
        assert scores.orientation == pytest.approx(expected, abs=1e-12)
        assert scores.orientation_raw == pytest.approx(expected, abs=1e-12)


def test_scores_do_not_depend_on_vertex_order_pose_or_scale(symmetric_pair):
    """A partly mirrored, noisy map (mirrored on one end of the shape, a tenth of the vertices sent
    to random vertices) scores the same after both shapes are permuted, rotated, translated and
    scaled, with their bases recomputed."""
    mesh_x, mesh_y, perm, mirrored = symmetric_pair
    gen = torch.Generator().manual_seed(5)
    p2p = torch.where(mesh_x.verts[perm, 1] > 0.3, mirrored, perm)
    noisy = torch.randperm(mesh_y.n_verts, generator=gen)[: mesh_y.n_verts // 10]
    p2p[noisy] = torch.randint(0, mesh_x.n_verts, (noisy.numel(),), generator=gen)
    base = MapScorer(mesh_x, mesh_y, *_bases(mesh_x, mesh_y)).score(p2p)
    assert 0.1 < base.orientation < 0.9 and base.coverage < 1.0  # the mirrored part and the noise show

    perm_x = torch.randperm(mesh_x.n_verts, generator=gen)  # new vertex i of x is old perm_x[i]
    perm_y = torch.randperm(mesh_y.n_verts, generator=gen)
    inv_x = torch.argsort(perm_x)
    new_x = _moved(mesh_x.permuted(perm_x), 7, scale=0.3)
    new_y = _moved(mesh_y.permuted(perm_y), 8, scale=4.0)
    moved = MapScorer(new_x, new_y, *_bases(new_x, new_y)).score(inv_x[p2p[perm_y]])
    assert moved.coverage == pytest.approx(base.coverage, abs=1e-12)
    assert moved.orientation_raw == pytest.approx(base.orientation_raw, abs=1e-12)
    assert moved.orientation == pytest.approx(base.orientation, abs=1e-6)
    assert base.laplacian > 1e-3 and moved.laplacian == pytest.approx(base.laplacian, rel=1e-6)
    stretch, moved_stretch = (_unit_edge_lengths(x, y).stretch(m) for x, y, m in
                              ((mesh_x, mesh_y, p2p), (new_x, new_y, inv_x[p2p[perm_y]])))
    assert stretch > 1e-3 and moved_stretch == pytest.approx(stretch, rel=1e-5)  # float32 positions


def test_bad_input_is_refused(symmetric_pair):
    mesh_x, mesh_y, perm, _ = symmetric_pair
    basis_x, basis_y = _bases(mesh_x, mesh_y)
    with pytest.raises(tf.ShapeError, match="k_smooth"):
        MapScorer(mesh_x, mesh_y, basis_x, basis_y, k_smooth=K + 1)
    with pytest.raises(tf.ShapeError, match="k_laplacian"):
        MapScorer(mesh_x, mesh_y, basis_x, basis_y, k_laplacian=1)
    with pytest.raises(tf.ShapeError, match="basis of mesh_y"):
        MapScorer(mesh_x, mesh_y, basis_x, tf.SpectralBasis.from_mesh(bumpy_sphere(2), K))
    with pytest.raises(tf.ShapeError, match="p2p_yx must hold"):
        MapScorer(mesh_x, mesh_y, basis_x, basis_y).score(perm[:-1])
    with pytest.raises(tf.ShapeError, match="at least one"):
        pick_best([])
    with pytest.raises(tf.ShapeError, match="margin must be >= 0"):
        pick_best([_scores(0.5)], margin=-0.1)
    with pytest.raises(tf.ShapeError, match="safeguard_margin"):
        MatchConfig(safeguard_margin=-0.01)
    with pytest.raises(tf.ShapeError, match="reserve_margin"):
        MatchConfig(reserve_margin=-0.01)
    with pytest.raises(tf.ShapeError, match="reserve_below is NaN"):
        MatchConfig(reserve_below=float("nan"))


def _scores(score: float, orientation: float | None = None) -> MapScores:
    orientation = score if orientation is None else orientation
    return MapScores(orientation=orientation, orientation_raw=orientation, laplacian=(orientation - score) / 2,
                     coverage=1.0, score=score)


def test_the_first_candidate_is_kept_unless_another_scores_higher_by_the_margin():
    """Near ties keep the primary (the model): two good maps of one pair score within thousandths of
    each other, so which one wins a tie is noise; a clearly better score, or a mirror's, still decides."""
    first, tie, better = _scores(0.70), _scores(0.71), _scores(0.75)
    assert pick_best([first, tie]) == 0 and pick_best([first, tie], margin=0.0) == 1
    assert pick_best([first, better]) == 1 and pick_best([first, tie, better]) == 2
    assert pick_best([first, _scores(0.70 + 0.02)], margin=0.02) == 0  # the margin itself is a tie
    assert pick_best([_scores(0.02), first]) == 1  # a mirror map as the primary is replaced
    assert pick_best([first, _scores(0.75), _scores(0.75)]) == 1  # the earliest of equal best ones


def test_a_candidate_better_on_the_laplacian_term_alone_does_not_replace_the_first():
    """The safeguard replaces the primary's mirror or limb-swapped maps, which lower its orientation;
    a higher score with no higher orientation (a smaller Laplacian residual only) keeps the primary."""
    first = _scores(0.61, orientation=0.777)  # the two-people pair that kept WKS's worse map
    assert pick_best([first, _scores(0.647, orientation=0.761)]) == 0
    assert pick_best([first, _scores(0.647, orientation=0.777)]) == 0  # equal orientation: still the first
    assert pick_best([first, _scores(0.647, orientation=0.79)]) == 1
    assert pick_best([first, _scores(0.647, orientation=0.761), _scores(0.64, orientation=0.9)]) == 2
    assert pick_best([_scores(0.02), _scores(0.70)]) == 1  # a mirror map as the primary is still replaced


def test_rivals_are_the_maps_the_safeguard_cannot_tell_from_the_kept_one():
    """A mirror image (orientation near 0) is never a rival, however well it keeps lengths, nor a
    map the safeguard scored lower by more than its margin; a map within the margin and of about
    the kept one's orientation is, whichever scored higher."""
    kept = _scores(0.70, orientation=0.88)
    close = _scores(0.69, orientation=0.86)  # within 0.02 and 0.05
    mirror = _scores(0.05, orientation=0.05)
    lower = _scores(0.67, orientation=0.88)  # scored 0.03 lower
    higher = _scores(0.75, orientation=0.85)  # kept by pick_best only for its lower orientation
    assert rivals([kept, close, mirror, lower, higher], 0) == [1, 4]
    assert rivals([kept, lower], 0, margin=0.05) == [1]
    assert rivals([close, kept], 1) == [0] and rivals([kept], 0) == []
    assert rivals([kept, _scores(0.69, orientation=0.82)], 0) == []  # 0.06 lower
    assert rivals([kept, _scores(0.69, orientation=0.82)], 0, orientation_tol=0.1) == [1]
    with pytest.raises(tf.ShapeError, match="kept must index"):
        rivals([kept], 1)
    with pytest.raises(tf.ShapeError, match="orientation_tol"):
        rivals([kept, close], 0, orientation_tol=-0.1)
    with pytest.raises(tf.ShapeError, match="margin"):
        rivals([kept, close], 0, margin=-0.1)


SMALL = MatchConfig(k=20, k_final=40, n_descriptors=30, zoomout_samples=0)


def test_auto_returns_the_picked_candidates_map():
    """``descriptor="auto"`` (the default) runs the shipped model and WKS and returns exactly the
    map of the one it picked (the model's, unless WKS scored higher by the margin); the
    single-descriptor runs report no scores."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    mesh_y = _moved(mesh_x, 4).permuted(perm)
    auto = match(mesh_x, mesh_y, config=SMALL)
    single = {name: match(mesh_x, mesh_y, config=SMALL, descriptor=name) for name in ("learned", "wks")}
    assert set(auto.candidates) == {"learned", "wks"} and auto.picked in single
    learned, wks = auto.candidates["learned"].score, auto.candidates["wks"].score
    first_pick = "wks" if wks > learned + SMALL.safeguard_margin else "learned"
    # both maps are exact on this isometric copy, so by default they are rivals (rival_agreement)
    assert auto.picked == (min(auto.rivals, key=auto.rivals.get) if auto.rivals else first_pick)
    assert torch.equal(auto.p2p_yx, single[auto.picked].p2p_yx)
    off = match(mesh_x, mesh_y, config=replace(SMALL, rival_agreement=0.0))
    assert off.picked == first_pick and not off.rivals  # without the tie-break the safeguard's pick is kept
    assert torch.equal(off.p2p_yx, single[first_pick].p2p_yx)
    assert torch.equal(auto.C_xy, single[auto.picked].C_xy)
    assert all(not r.candidates and r.picked == name for name, r in single.items())
    assert "safeguard" in auto.timings
    # with the rivals' polish, the less stretched of the polished maps, each a candidate's own
    rival = match(mesh_x, mesh_y, config=replace(SMALL, polish_rivals=True))
    assert rival.picked == (min(rival.rivals, key=rival.rivals.get) if rival.rivals else first_pick)
    assert torch.equal(rival.p2p_yx, single[rival.picked].p2p_yx)
    # scoring the maps before ZoomOut refines only the kept one, and it is still that one's map
    early = match(mesh_x, mesh_y, config=replace(SMALL, safeguard_before_refine=True))
    assert set(early.candidates) == {"learned", "wks"}
    assert torch.equal(early.p2p_yx, single[early.picked].p2p_yx)
    assert torch.equal(early.p2p_yx_init, single[early.picked].p2p_yx_init)


def test_unknown_descriptor_name_is_refused():
    mesh = bumpy_sphere(2)
    with pytest.raises(tf.ShapeError, match="descriptor must be one of"):
        match(mesh, mesh, config=SMALL, descriptor="hks")
    with pytest.raises(tf.ShapeError, match="empty mapping"):
        match(mesh, mesh, config=SMALL, descriptor={})


def test_safeguard_rejects_a_candidate_whose_map_is_wrong():
    """A candidate of random channels (a map with no structure) loses to WKS, whichever order the
    candidates come in, and the result is then exactly WKS's map."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(1))
    mesh_y = _moved(mesh_x, 5).permuted(perm)

    def noise(mesh, basis):
        return torch.randn(mesh.n_verts, 30, generator=torch.Generator().manual_seed(mesh.n_verts), dtype=torch.float64)

    wks_only = match(mesh_x, mesh_y, config=SMALL, descriptor="wks")
    for candidates in ({"noise": noise, "wks": None}, {"wks": None, "noise": noise}):
        result = match(mesh_x, mesh_y, config=SMALL, descriptor=candidates)
        assert result.picked == "wks"
        assert result.candidates["noise"].score < result.candidates["wks"].score
        assert torch.equal(result.p2p_yx, wks_only.p2p_yx)


def test_reserves_run_only_when_no_map_scores_above_the_threshold():
    """Reserve candidates run only when the safeguard's pick scores below ``reserve_below``; then
    the best map of all is kept by the same rule (here WKS's, exactly, over two structureless
    candidates), and otherwise the result is that of the candidates alone."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(3))
    mesh_y = _moved(mesh_x, 7).permuted(perm)

    def noise(seed: int):
        def describe(mesh, basis):
            return torch.randn(mesh.n_verts, 30, generator=torch.Generator().manual_seed(seed + mesh.n_verts),
                               dtype=torch.float64)
        return describe

    candidates = Candidates({"noise": noise(0), "noise2": noise(1)}, reserves={"wks": None})
    alone = match(mesh_x, mesh_y, config=replace(SMALL, reserve_below=None), descriptor=candidates)  # never
    assert set(alone.candidates) == set(candidates)
    best = max(s.score for s in alone.candidates.values())
    wks_only = match(mesh_x, mesh_y, config=SMALL, descriptor="wks")
    rescued = match(mesh_x, mesh_y, config=replace(SMALL, reserve_below=best + 0.01), descriptor=candidates)
    assert set(rescued.candidates) == {"noise", "noise2", "wks"} and rescued.picked == "wks"
    assert rescued.reserves == ["wks"] and alone.reserves == []
    assert rescued.candidates["wks"].score > best + SMALL.reserve_margin
    assert torch.equal(rescued.p2p_yx, wks_only.p2p_yx)
    above = match(mesh_x, mesh_y, config=replace(SMALL, reserve_below=best - 0.01), descriptor=candidates)
    assert set(above.candidates) == set(candidates) and torch.equal(above.p2p_yx, alone.p2p_yx)
    # "auto": the shipped reserve model, also once resolved (as eval's workers load it); another
    # named descriptor has none
    auto = match(mesh_x, mesh_y, config=replace(SMALL, reserve_below=2.0))  # scores are at most 1
    assert set(auto.candidates) == {"learned", "wks", "reserve"}
    resolved = resolve_descriptor("auto", SMALL)
    assert isinstance(resolved, Candidates) and set(resolved) == {"learned", "wks"}
    assert set(resolved.reserves) == {"reserve"}
    again = match(mesh_x, mesh_y, config=replace(SMALL, reserve_below=2.0), descriptor=resolved)
    assert again.picked == auto.picked and torch.equal(again.p2p_yx, auto.p2p_yx)
    assert resolve_descriptor("learned", SMALL).reserves == {} and resolve_descriptor("wks", SMALL).reserves == {}


def test_a_reserve_replaces_the_kept_map_only_when_it_scores_higher_by_the_margin():
    """:func:`pick_reserve`: the highest of the reserves that beat the kept score by more than the
    margin, whatever their orientation; ``None`` when none does."""
    def scores(score: float, orientation: float) -> MapScores:
        return MapScores(orientation, orientation, 0.0, 1.0, score)

    kept = scores(0.30, 0.9)
    assert pick_reserve(kept, [scores(0.39, 0.95)], margin=0.1) is None
    assert pick_reserve(kept, [scores(0.41, 0.50)], margin=0.1) == 0  # a lower orientation does not stop it
    assert pick_reserve(kept, [scores(0.45, 0.8), scores(0.60, 0.7), scores(0.60, 0.9)], margin=0.1) == 1
    assert pick_reserve(kept, [], margin=0.1) is None
    with pytest.raises(tf.ShapeError, match="margin must be >= 0"):
        pick_reserve(kept, [kept], margin=-0.1)


def test_the_cli_says_when_the_reserve_ran_and_whether_its_map_was_kept(capsys):
    from torch_fmaps.cli.commands import print_result
    from torch_fmaps.pipeline import MatchResult

    def result(picked: str, reserves: list[str]) -> MatchResult:
        scores = {"learned": MapScores(0.6, 0.7, 0.2, 0.8, 0.2), "wks": MapScores(0.5, 0.6, 0.3, 0.8, -0.1),
                  "reserve": MapScores(0.8, 0.9, 0.1, 0.9, 0.6)}
        return MatchResult(torch.zeros(3, dtype=torch.long), torch.eye(2), torch.eye(2), lambda: None,
                           picked=picked, candidates={n: scores[n] for n in ["learned", "wks", *reserves]},
                           reserves=reserves)

    print_result(result("reserve", ["reserve"]), MatchConfig())
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("reserve:")]
    assert len(lines) == 1 and "below 0.5" in lines[0] and "kept reserve's map" in lines[0]
    print_result(result("learned", ["reserve"]), MatchConfig())
    assert "kept the pick (no reserve scored 0.1 above it)" in capsys.readouterr().out
    print_result(result("learned", []), MatchConfig())
    assert "reserve:" not in capsys.readouterr().out


def test_reserve_below_flag():
    from torch_fmaps.cli.options import match_config
    from torch_fmaps.cli.parser import build_parser

    parse = build_parser().parse_args
    assert match_config(parse(["match", "x", "y"])).reserve_below == MatchConfig().reserve_below
    assert match_config(parse(["match", "x", "y", "--reserve-below", "0.25"])).reserve_below == 0.25
    assert match_config(parse(["match", "x", "y", "--reserve-below", "off"])).reserve_below is None
    with pytest.raises(SystemExit):
        parse(["match", "x", "y", "--reserve-below", "high"])


def test_polished_rivals_keep_the_map_that_keeps_edge_lengths():
    """Two orientation-keeping candidates (WKS with 30 and with 12 energies) are both polished; the
    result is the map, exactly, of the one whose polished map stretches y's edges less, and the
    stretches reported are those of the single-candidate matches' maps."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(2))
    mesh_y = _moved(mesh_x, 6).permuted(perm)
    candidates = {"wks30": wks_descriptor(30), "wks12": wks_descriptor(12)}
    result = match(mesh_x, mesh_y, config=replace(SMALL, polish_rivals=True), descriptor=candidates)
    assert set(result.rivals) == set(candidates)  # the two are rivals here
    single = {name: match(mesh_x, mesh_y, config=SMALL, descriptor=fn) for name, fn in candidates.items()}
    edges = _unit_edge_lengths(mesh_x, mesh_y)  # match compares the unit-area shapes
    for name, r in single.items():
        assert result.rivals[name] == pytest.approx(edges.stretch(r.p2p_yx), rel=1e-6)
    assert result.picked == min(result.rivals, key=result.rivals.get)
    assert torch.equal(result.p2p_yx, single[result.picked].p2p_yx)


def test_polish_rivals_flag():
    from torch_fmaps.cli.options import match_config
    from torch_fmaps.cli.parser import build_parser

    parse = build_parser().parse_args
    assert not match_config(parse(["match", "x", "y"])).polish_rivals
    assert match_config(parse(["match", "x", "y", "--polish-rivals"])).polish_rivals


def test_map_agreement_is_the_mean_distance_in_vertex_spacings():
    """Closed form on a chain of points ``h`` apart: a map moved by one vertex everywhere is ``h``
    away, i.e. ``h / sqrt(area / n)`` spacings; the same map is 0 away."""
    n, h, area = 50, 0.1, 2.0
    verts = torch.zeros(n, 3, dtype=torch.float64)
    verts[:, 0] = h * torch.arange(n, dtype=torch.float64)
    p2p = torch.arange(n - 1)
    assert map_agreement(verts, area, p2p, p2p) == 0.0
    assert map_agreement(verts, area, p2p, p2p + 1) == pytest.approx(h / (area / n) ** 0.5, rel=1e-12)
    half = p2p.clone()
    half[::2] += 1  # 25 of the 49 moved by one vertex
    assert map_agreement(verts, area, p2p, half) == pytest.approx(h * 25 / 49 / (area / n) ** 0.5, rel=1e-12)
    with pytest.raises(tf.ShapeError, match="index x's 50 vertices"):
        map_agreement(verts, area, p2p, p2p + 2)
    with pytest.raises(tf.ShapeError, match="two \\(n_y,\\) index vectors"):
        map_agreement(verts, area, p2p, p2p[:-1])
    with pytest.raises(tf.ShapeError, match="area_x must be positive"):
        map_agreement(verts, 0.0, p2p, p2p)


def test_by_default_only_rivals_whose_maps_agree_are_polished(monkeypatch):
    """Two candidates with the same descriptor give the same map: by default each is polished and
    the result is that map; when the maps are reported far apart (above ``rival_agreement``) no
    rival is polished unless ``polish_rivals`` asks for all of them."""
    import torch_fmaps.pipeline as pipeline

    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(3))
    mesh_y = _moved(mesh_x, 7).permuted(perm)
    candidates = {"a": wks_descriptor(30), "b": wks_descriptor(30)}
    alone = match(mesh_x, mesh_y, config=SMALL, descriptor={"a": wks_descriptor(30)})
    same = match(mesh_x, mesh_y, config=SMALL, descriptor=candidates)
    assert set(same.rivals) == {"a", "b"} and same.picked == "a"  # equal stretch: the safeguard's pick
    assert torch.equal(same.p2p_yx, alone.p2p_yx)
    monkeypatch.setattr(pipeline, "map_agreement", lambda *args: SMALL.rival_agreement * 1.01)
    apart = match(mesh_x, mesh_y, config=SMALL, descriptor=candidates)
    assert not apart.rivals and apart.picked == "a" and torch.equal(apart.p2p_yx, alone.p2p_yx)
    every = match(mesh_x, mesh_y, config=replace(SMALL, polish_rivals=True), descriptor=candidates)
    assert set(every.rivals) == {"a", "b"}


def test_rival_agreement_must_be_non_negative():
    with pytest.raises(tf.ShapeError, match="rival_agreement must be >= 0"):
        MatchConfig(rival_agreement=-0.1)
