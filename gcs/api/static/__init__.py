"""Static files of the plan viewer (a package so that they ship in the wheel)."""
