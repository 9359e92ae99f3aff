

def test_animation_html_is_self_contained():
    """The book renders offline: the player keeps its frames and buttons, and references nothing remote."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from bhutils.plotting import animation_html

    fig, ax = plt.subplots()
    (line,) = ax.plot([0, 1], [0, 0])
    anim = animation.FuncAnimation(fig, lambda k: line.set_ydata([0, k]), frames=3)
    html = animation_html(anim, default_mode="once").data
    plt.close(fig)
    assert "http://" not in html and "https://" not in html
    assert html.count("data:image/png;base64") == 3
    assert "▶" in html and "⏸" in html and 'class="fa ' not in html
