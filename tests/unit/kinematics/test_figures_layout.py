"""The figures a reader opens have nothing over their titles or over another panel (issue 31: the workspace
figure's legend ran over its title and off the figure)."""

from __future__ import annotations

from wristctl.kinematics import load_model
from wristctl.kinematics.figures import layout_problems, pyplot, save_figure
from wristctl.kinematics.workspace import workspace_figure


def test_the_workspace_figure_has_no_legend_over_a_title_or_a_panel(cfg, tmp_path):
    fig = workspace_figure([load_model(cfg.wrist, n) for n in ("inconstant", "constant")], n=15)
    assert layout_problems(fig) == []
    assert save_figure(fig, tmp_path / "ws.png").stat().st_size > 0


def test_a_legend_over_a_title_is_found():
    """The check itself: the old workspace legend's placement (anchored above the axes, at its right) is found."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1], label="a long label of a curve")
    ax.set_title("Largest bending angle theta_max(phi) (deg)")
    ax.legend(loc="upper right", bbox_to_anchor=(1.3, 1.12))
    found = layout_problems(fig)
    plt.close(fig)
    assert found and "runs over the title 'Largest bending angle" in found[0], found
