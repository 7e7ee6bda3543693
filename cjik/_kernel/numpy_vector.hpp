// Float64 NumPy vectors taken in place by the kernels' builtins (step.cpp, cycle.cpp): the
// NumPy C API reads one in a few nanoseconds (nanobind's ndarray casts go through DLPack
// capsules). Included after <numpy/arrayobject.h>, in each module's own translation unit.
#pragma once

// the data of a float64 NumPy vector of n entries, C-contiguous, aligned and in native byte
// order; else nullptr
inline const double* vector_data(PyObject* o, int n) {
  if (!PyArray_Check(o)) return nullptr;
  auto* a = reinterpret_cast<PyArrayObject*>(o);
  if (PyArray_TYPE(a) != NPY_DOUBLE || PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) != n ||
      !PyArray_ISCARRAY_RO(a))
    return nullptr;
  return static_cast<const double*>(PyArray_DATA(a));
}

// the same for a writable vector of at least n entries (an output buffer); else nullptr
inline double* writable_vector_data(PyObject* o, int n) {
  if (!PyArray_Check(o)) return nullptr;
  auto* a = reinterpret_cast<PyArrayObject*>(o);
  if (PyArray_TYPE(a) != NPY_DOUBLE || PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) < n ||
      !PyArray_ISCARRAY(a))
    return nullptr;
  return static_cast<double*>(PyArray_DATA(a));
}
