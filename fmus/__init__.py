"""The three hfv-cosim FMUs and their maths. Modules here import each other relatively, so this
package also works under the unique name each FMU bundles it as (see cosim/build.py)."""

#: The FMU's guid in a bundled copy (written by cosim/build.py); None in the source tree.
BUILD_GUID = None

#: The FMI version of this copy: 2 in the source tree and FMI 2.0 bundles, 3 in FMI 3.0 bundles
#: (written by cosim/build.py). It selects the mapping fmus.common.slave.CoSimSlave derives from.
FMI_VERSION = 2
