# Belief about one physical property: Gaussian mean and standard deviation in SI units.

string name     # shape, size, visual_texture, stiffness, mass or friction
string unit     # SI unit: "m", "Pa", "kg", or "1" (dimensionless), "class" for shape
float64 mean
float64 std     # >= 0; 0 for ground truth
