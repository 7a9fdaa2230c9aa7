"""The README's five steps in Python, composed from what the README and the docs show only.

Run it with ``python docs/five_steps.py`` (about 20 s on a 2-core CPU, most of it the shipped
network); ``tests/test_five_steps.py`` runs it in CI and checks that every Python block of the
README's "Use it from Python" section is here verbatim, so the two cannot drift apart.
Needs vpp4dc with the embedded sample (``vpp4dc[demo]``) and vpp4dc-onnx or vpp4dc-torch.
"""

from __future__ import annotations


def main() -> dict[str, object]:
    """Run the five steps; return what each produced (for the test)."""
    # --- step 1: complete a frame
    from vpp4dc import Pipeline, VirtualRig
    from vpp4dc.datasets import motorcycle

    s = motorcycle()  # the embedded sample: image, sparse_depth (5 % of the GT as hints), gt_depth, intrinsics
    pipe = Pipeline(rig=VirtualRig(s.intrinsics, baseline=s.baseline), matcher="sgm")
    out = pipe.complete(s.image, s.sparse_depth)
    out.depth  # (H, W) float32 metres (holes filled from the nearest estimate)
    # --- end

    # --- step 2: swap the pattern and the matcher
    import attrs
    from vpp4dc import create_matcher

    variant = attrs.evolve(pipe, pattern="adaptive", matcher=create_matcher("sgm", num_disparities=128))
    out2 = variant.complete(s.image, s.sparse_depth)
    # --- end

    # --- step 3: the shipped network
    from vpp4dc import UnknownNameError

    try:
        network = create_matcher("onnx", model="vpp-synth")  # vpp4dc-onnx: ONNX Runtime, no torch
    except UnknownNameError:
        network = create_matcher("raft-stereo", weights="vpp-synth")  # vpp4dc-torch: the same weights
    net = attrs.evolve(pipe, pattern="adaptive", matcher=network)
    best = net.complete(s.image, s.sparse_depth)
    # --- end

    # --- step 4: metrics on the pixels that are not hints
    from vpp4dc import depth_metrics, linear_interpolation

    for name, depth in [("VPP + SGM", out.depth), ("VPP + vpp-synth", best.depth),
                        ("linear", linear_interpolation(s.sparse_depth))]:
        m = depth_metrics(depth, s.gt_depth, exclude=s.sparse_depth > 0)
        print(f"{name}: MAE {m.mae:.3f} m, RMSE {m.rmse:.3f} m on {m.n} pixels")
    # --- end

    # --- step 5: a batch of two frames with different intrinsics
    K = s.intrinsics
    first = (s.image[150:342, 200:456], s.sparse_depth[150:342, 200:456], K.cropped(left=200, top=150))
    second = (s.image[150:342, 300:556], s.sparse_depth[150:342, 300:556], K.cropped(left=300, top=150))
    outs = net.complete_batch([first, second])  # one compute_batch call: the two frames share a size
    [o.depth.shape for o in outs]  # [(192, 256), (192, 256)]
    # --- end

    return {"sample": s, "sgm": out, "variant": out2, "network": best, "batch": outs, "frames": [first, second],
            "pipelines": {"sgm": pipe, "variant": variant, "network": net}}


if __name__ == "__main__":
    main()
