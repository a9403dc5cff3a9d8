"""Estimation stage: LED detection, the seed paper's compensated solver, a continuous-time
estimator, Cramér-Rao bounds, and scoring against truth (``v2v evaluate``).

Never imports mitsuba or drjit. Public API:
    estimate.detect.detect_lamps(signal) -> Detection
    estimate.solver.solve_position(uv, R_world_cam, K, lamp_offset_m, t_capture_s, t_ref_s, v_rel_mps)
    estimate.track.paper_track(obs), estimate.track.continuous_track(obs)
    estimate.measure.measure_frame(fid, path, log, lamps) -> (record, FrameObs | None)
    estimate.evaluate.estimate_dataset(ds) -> (records, info); estimate.evaluate.evaluate(dir, out)
    estimate.scoring.summarize(records, info, name, has_truth) -> summary.json's content
"""
