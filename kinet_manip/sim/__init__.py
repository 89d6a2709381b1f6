"""The push world: arenas, objects, cameras and the robosuite task (no torch here). Importing the
package imports nothing; the modules that need robosuite import it through `robosuite_quiet`."""
