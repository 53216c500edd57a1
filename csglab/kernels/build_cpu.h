/* csglab/kernels/build_cpu.h: every kernel library says which CPU it was built for (setup.py passes
   CSG_BUILD_CPU, csglab.ckernels.cpu_tag() of the building machine), so that csglab.ckernels never loads a
   -march=native library on a CPU it was not built for. */
#ifndef CSG_BUILD_CPU
#define CSG_BUILD_CPU ""
#endif
const char *csg_build_cpu(void);
const char *csg_build_cpu(void) { return CSG_BUILD_CPU; }
