-- One line per recorded session: messages, frames, what was unpaired or lost, calibration.
SELECT session, file, messages, frames, unpaired_rgb, unpaired_depth,
       lost_bytes, lost_chunks, lost_messages,
       rgb_width, rgb_height, rgb_fx, depth_width, depth_height, depth_fx,
       tf_tx, tf_ty, tf_tz
FROM frames_sessions
ORDER BY session;
