"""The three hfv-cosim FMUs and their maths. Modules here import each other relatively, so this
package also works under the unique name each FMU bundles it as (see cosim/build.py)."""

#: The FMU's guid in a bundled copy (written by cosim/build.py); None in the source tree.
BUILD_GUID = None
