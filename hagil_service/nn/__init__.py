"""Networks: HagilNet, the MLP of the paper."""

from hagil_service.nn.hagilnet import HagilNet, NetConfig

__all__ = ["HagilNet", "NetConfig"]
