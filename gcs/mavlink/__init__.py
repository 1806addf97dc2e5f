"""The MAVLink side of the product: plans to verified missions (or streamed setpoints) on a fleet.

Entry points: ``upload.upload_fleet`` (verified uploads), ``export.export_plan`` (files),
``fly.fly_trajectories`` / ``fly.start_fleet_missions`` (flying). See docs/mavlink.md.
"""
