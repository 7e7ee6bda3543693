// The robot model from its text serialisation (Model.saveToString() on the Python side).
// Its own translation unit: Boost.Serialization is most of the kernel's compile time, and
// the step (step.cpp) then rebuilds without it.
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

#include <string>

void cjik_load_model(pinocchio::Model& model, const std::string& text) {
  model.loadFromString(text);
}
