/* Memory map of QEMU's `mps2-an386` (Arm MPS2 with the AN386 FPGA image, Cortex-M4), as QEMU
 * models it (hw/arm/mps2.c): 4 MiB ZBT SSRAM1 at 0x0000_0000 holds the vector table and the
 * code (QEMU's -kernel loads the ELF there; it plays the part of flash), 4 MiB ZBT SSRAM2/3
 * at 0x2000_0000 is the data RAM. The stack grows down from the top of RAM (cortex-m-rt's
 * default `_stack_start`). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
