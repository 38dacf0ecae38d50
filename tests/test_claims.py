"""The paper's qualitative claims (Section 5.3) and Theorems 2-4 on its own scenario."""

from bilateral.studies.claims import check_claims


def test_every_claim_holds_in_continuous_mode(paper_study):
    claims = paper_study.claims
    assert len(claims) == 11
    failed = [c.line() for c in claims if c.holds is not True]
    assert not failed, "\n".join(failed)


def test_claims_can_fail(paper, paper_study):
    """Swap the proposed controller's results for the baseline's: the proposed-specific claims must fail."""
    metrics = dict(paper_study.metrics)
    results = dict(paper_study.results)
    metrics["proposed"], results["proposed"] = metrics["baseline"], results["baseline"]
    verdicts = {c.section + c.text: c.holds for c in check_claims(paper, results, metrics)}
    assert verdicts["4 < t ≤ 6proposed drives e_P, e_F to zero"] is False
    assert any(v is False for k, v in verdicts.items() if k.startswith("2 < t ≤ 4composite"))


def test_proposed_beats_everyone_under_disturbances(paper_study):
    m = paper_study.metrics
    for phase in ("time-varying", "constant"):
        for e in ("e_P_rms", "e_F_rms"):
            best = min(m, key=lambda c: m[c]["phases"][phase][e])
            assert best == "proposed", (phase, e, best)
