"""The numpy engine: no ROS and no torch may be imported from here."""
